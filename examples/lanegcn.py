"""LaneGCN: a lane-graph convolution teacher, a mapless baseline (actor net, actor-to-actor
attention and header) and a FOKD student distilled on the agent feature after A2A.

Small defaults that run in minutes on a 2-core CPU (the synthetic town; too short for good
numbers: the point is the steps). On Argoverse 1 mini (``FOKD_DATA`` set):

    python examples/lanegcn.py
    python examples/lanegcn.py --data av1-mini:train --val-data av1-mini:val --epochs 16
"""

from __future__ import annotations

from three_models import (
    distill_options,
    distill_student,
    example_config,
    print_table,
    train_mapless,
    train_teacher,
)


def main() -> None:
    args, config = example_config(
        "lanegcn", __doc__, "synthetic:scenes=200", "synthetic:scenes=60,seed=1000", 2
    )
    # 1. the map-based teacher and 2. the mapless baseline, same budget
    teacher = train_teacher(config)
    mapless = train_mapless(config)
    # 3. the mapless student, distilled from the teacher (LaneGCN's paper weights: lambda_fd 10
    #    and lambda_od 1, decayed at epoch 30)
    student = distill_student(config, distill_options(config, teacher, args))
    # 4. the three on held-out scenes
    print_table({"teacher": teacher, "mapless": mapless, "FOKD": student}, config, args.val_data)


if __name__ == "__main__":
    main()
