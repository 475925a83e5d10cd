"""Ship trained networks: export checkpoints to ``weights/`` and write their model card.

For every ``NAME=CKPT`` given, ``weights/NAME.safetensors`` is written with
``fokd export`` (:func:`fokd_pyg.training.export.export_trained`), evaluated on
``--val-data`` (focal agents, K = 6) with the same code as ``fokd eval``, and entered in
``weights/manifest.json`` (file, SHA-256, size, config, metrics, the command that trained
it) and in the model card ``weights/README.md``. Names say backbone and role:
``hivt-64_av1-mini_teacher``, ``..._mapless``, ``..._fokd``, ``..._self-distilled``.

    FOKD_DATA=../shared/data python benchmarks/make_weights.py \\
        hivt-64_av1-mini_teacher=runs/efficacy/.../teacher/last.pt \\
        --command hivt-64_av1-mini_teacher="fokd train --backbone hivt-64 ..."
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
from typing import Any

from results_file import commit_label
from torch_geometric.loader import DataLoader

from fokd_pyg.evaluate import evaluate
from fokd_pyg.training import TrainConfig, load_dataset, load_trained
from fokd_pyg.training.export import export_trained

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
LIMIT_BYTES = 4 * 1024 * 1024

CARD_HEAD = """# Pretrained weights

Trained networks of this library as self-describing safetensors files (weights plus the
run's config in the metadata; reading one runs no code). Every command that takes a
checkpoint reads them:

```bash
fokd eval --ckpt weights/hivt-64_av1-mini_teacher.safetensors --data av1-mini:val
fokd distill --teacher weights/hivt-64_av1-mini_teacher.safetensors --out runs/student
```

**Licence.** These networks were trained on Argoverse 1.1 data, which is licensed under
CC BY-NC-SA 4.0: the weights are for **non-commercial use only**, and works built on them
carry the same licence (see the Argoverse terms of use).

`weights/manifest.json` holds the same facts in machine-readable form; a test evaluates
every file on the validation data and checks the numbers below (to 1e-6).
"""


def evaluate_file(path: Path, val_data: str, cache_dir: str) -> dict[str, float]:
    """The metrics ``fokd eval --ckpt PATH --data VAL`` prints, as a dict."""
    model, config = load_trained(path)
    config.cache_dir = cache_dir
    loader = DataLoader(load_dataset(val_data, config, progress=False), batch_size=32)
    return evaluate(model, loader)


def card(entries: dict[str, dict[str, Any]]) -> str:
    """The model card: one section per file."""
    lines = [CARD_HEAD]
    for entry in entries.values():
        config = entry["config"]
        metrics = ", ".join(f"{k} {v:.4f}" for k, v in entry["metrics"].items())
        lines += [
            f"## `{entry['file']}`",
            "",
            f"- role: {entry['role']}; backbone `{config['backbone']}`, input "
            f"`{config['input']}`, {entry['parameters']:,} parameters",
            f"- data: `{config['data']}`, seed {config['seed']}, {config['epochs']} epochs, "
            f"batch {config['batch_size']}, lr {config['lr']}"
            + (f", warm-up {w:g} epoch(s)" if (w := config.get("warmup_epochs")) else ""),
            f"- trained with: `{entry['command']}` (code at commit {entry['trained_at']})",
            f"- exported at commit {entry['exported_at']} on {entry['date']}",
            f"- `{entry['val_data']}` (focal agents, K = 6): {metrics}",
            f"- SHA-256 `{entry['sha256']}` ({entry['bytes']:,} bytes)",
        ]
        if entry.get("note"):
            lines.append(f"- note: {entry['note']}")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="NAME=CHECKPOINT")
    parser.add_argument("--val-data", default="av1-mini:val")
    parser.add_argument("--command", action="append", default=[], help="NAME=COMMAND")
    parser.add_argument("--role", action="append", default=[], help="NAME=ROLE")
    parser.add_argument("--trained-at", default=None, help="commit of the training code")
    parser.add_argument("--note", action="append", default=[], help="NAME=TEXT on the card")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    args = parser.parse_args()
    commands = dict(item.split("=", 1) for item in args.command)
    roles = dict(item.split("=", 1) for item in args.role)
    manifest_path = WEIGHTS / "manifest.json"
    entries = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    commit = commit_label()
    today = datetime.date.today().isoformat()
    for item in args.runs:
        name, ckpt = item.split("=", 1)
        out, sha = export_trained(ckpt, WEIGHTS / f"{name}.safetensors")
        size = out.stat().st_size
        if size > LIMIT_BYTES:
            out.unlink()
            raise SystemExit(f"{out}: {size:,} bytes, over the 4 MiB limit")
        model, config = load_trained(out)
        entries[name] = {
            "file": f"weights/{out.name}",
            "role": roles.get(name, name.rsplit("_", 1)[-1]),
            "sha256": sha,
            "bytes": size,
            "parameters": sum(p.numel() for p in model.parameters()),
            "config": {k: getattr(config, k) for k in TrainConfig.__dataclass_fields__},
            "command": commands.get(name, ""),
            "trained_at": args.trained_at or commit,
            "exported_at": commit,
            "date": today,
            "val_data": args.val_data,
            "metrics": evaluate_file(out, args.val_data, args.cache_dir),
        }
        print(name, entries[name]["metrics"])
    for item in args.note:
        name, text = item.split("=", 1)
        entries[name]["note"] = text
    manifest_path.write_text(json.dumps(entries, indent=2, sort_keys=True) + "\n")
    (WEIGHTS / "README.md").write_text(card(entries))
    print(f"wrote {manifest_path} and {WEIGHTS / 'README.md'}")


if __name__ == "__main__":
    main()
