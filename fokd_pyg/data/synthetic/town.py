"""``SyntheticTown``: a procedural scene source where the map decides the future.

Scene ``i`` is generated from ``numpy.random.default_rng([seed, i])`` alone, so scenes
are deterministic per parameters and independent of access order. It picks one of
``towns`` road networks (each built once per source, lazily, from ``[seed, 10**6 + t]``)
and then:

1. plans an agent (with probability ``junction_share``) towards a junction, so that it
   reaches it within 1.5 s after the current step (its history shows the approach,
   not the turn), or, at an all-way stop, stops at the line 1.5 to 4 s before it and
   waits; it takes a turning branch with probability ``turn_bias``;
2. places traffic around it: vehicles on the lanes within 75 m (some change lanes),
   0-2 vehicles ahead on its own route, cyclists on outer lanes, pedestrians on the
   sidewalks and parked cars at the kerb;
3. simulates ``warmup + T`` steps (:mod:`~fokd_pyg.data.synthetic.traffic`) and keeps
   the last ``T`` (10 Hz);
4. picks the focal agent: with probability ``turn_bias`` a vehicle within 40 m of the
   planned one whose future turns or curves (:func:`~fokd_pyg.data.stats.turning_mask`),
   else the planned one; the AV is the moving vehicle closest to the focal agent.

An agent is observed while it is within ``sensor_range`` of the AV (the focal agent at
every step), so agents enter and leave the view; tracks get Gaussian noise of
``noise`` metres per coordinate. The scene holds the whole lanes that come within
``map_radius`` of the focal agent's current position, with their lane graph.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fokd_pyg.data.synthetic.scenario import ScenarioConfig, Town, generate_scene
from fokd_pyg.scene import Scene

__all__ = ["GENERATOR_VERSION", "TIMINGS", "SyntheticTown"]

#: Bumped whenever the generator's output changes (part of ``cache_key``).
GENERATOR_VERSION = 2
#: timing name -> (observed steps, future steps) at 10 Hz.
TIMINGS: dict[str, tuple[int, int]] = {"av1": (20, 30), "av2": (50, 60)}


class SyntheticTown:
    """Procedural scenes (see the module docstring); implements ``SceneSource``.

    Args:
        scenes: Number of scenes.
        seed: Master seed.
        timing: ``"av1"`` (20 observed + 30 future steps) or ``"av2"`` (50 + 60).
        towns: Size of the pool of road networks.
        map_radius: Lanes coming this close to the focal agent are in the scene (m).
        sensor_range: Agents farther than this from the AV are unobserved (m).
        noise: Standard deviation of the track noise per coordinate (m).
        warmup: Simulated steps before the recorded window.
        junction_share: Share of scenes whose focal agent is planned through a junction.
        turn_bias: Probability that such a focal agent takes a turning branch.
    """

    name = "synthetic"
    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(
        self,
        scenes: int = 1000,
        seed: int = 0,
        timing: str = "av1",
        towns: int = 8,
        map_radius: float = 80.0,
        sensor_range: float = 70.0,
        noise: float = 0.07,
        warmup: int = 20,
        junction_share: float = 0.85,
        turn_bias: float = 0.85,
    ) -> None:
        if timing not in TIMINGS:
            raise ValueError(f"timing must be one of {sorted(TIMINGS)}, got {timing!r}")
        if scenes < 0 or towns < 1 or seed < 0:
            raise ValueError(
                f"need scenes >= 0, towns >= 1 and seed >= 0, got {scenes}, {towns}, {seed}"
            )
        self.scenes, self.seed, self.timing, self.towns = int(scenes), int(seed), timing, int(towns)
        self.map_radius, self.sensor_range, self.noise = (
            float(map_radius),
            float(sensor_range),
            float(noise),
        )
        self.warmup, self.junction_share = int(warmup), float(junction_share)
        self.turn_bias = float(turn_bias)
        self.historical_steps, self.future_steps = TIMINGS[timing]
        self.config = ScenarioConfig(
            historical_steps=self.historical_steps,
            future_steps=self.future_steps,
            warmup=self.warmup,
            junction_share=self.junction_share,
            turn_bias=self.turn_bias,
            sensor_range=self.sensor_range,
            noise=self.noise,
            map_radius=self.map_radius,
        )
        self._towns: dict[int, Town] = {}

    def __len__(self) -> int:
        return self.scenes

    def cache_key(self) -> dict[str, Any]:
        return {
            "source": "synthetic",
            "version": GENERATOR_VERSION,
            "scenes": self.scenes,
            "seed": self.seed,
            "timing": self.timing,
            "towns": self.towns,
            "map_radius": self.map_radius,
            "sensor_range": self.sensor_range,
            "noise": self.noise,
            "warmup": self.warmup,
            "junction_share": self.junction_share,
            "turn_bias": self.turn_bias,
        }

    def __getstate__(self) -> dict[str, Any]:
        # Worker processes rebuild the road networks lazily: small pickles.
        state = dict(self.__dict__)
        state["_towns"] = {}
        return state

    def __repr__(self) -> str:
        return f"SyntheticTown(scenes={self.scenes}, seed={self.seed}, timing={self.timing!r})"

    def town(self, t: int) -> Town:
        """Road network ``t`` of the pool (built on first use)."""
        if t not in self._towns:
            self._towns[t] = Town(np.random.default_rng([self.seed, 10**6 + t]))
        return self._towns[t]

    def __getitem__(self, index: int) -> Scene:
        if not -self.scenes <= index < self.scenes:
            raise IndexError(f"scene index {index} out of range for {self.scenes} scenes")
        index %= self.scenes
        rng = np.random.default_rng([self.seed, index])
        t = int(rng.integers(self.towns))
        return generate_scene(self.config, self.town(t), rng, f"town{t}-{self.seed}-{index:06d}")
