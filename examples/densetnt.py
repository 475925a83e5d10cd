"""DenseTNT: a goal-based map teacher, a mapless regression student of the same encoder
as the baseline, and a FOKD student distilled with the goal heat-map output KD.

Small defaults that run in minutes on a 2-core CPU (the synthetic town; too short for good
numbers: the point is the steps). On Argoverse 1 mini (``FOKD_DATA`` set):

    python examples/densetnt.py
    python examples/densetnt.py --data av1-mini:train --val-data av1-mini:val --epochs 16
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
        "densetnt", __doc__, "synthetic:scenes=200", "synthetic:scenes=60,seed=1000", 2
    )
    # 1. the map-based teacher and 2. the mapless baseline, same budget
    teacher = train_teacher(config)
    mapless = train_mapless(config)
    # 3. the mapless student, distilled from the teacher (goal heat-map KD with the paper's
    #    weights: lambda_fd 1, lambda_od 50 -> 0.1 at epoch 10)
    student = distill_student(config, distill_options(config, teacher, args))
    # 4. the three on held-out scenes
    print_table({"teacher": teacher, "mapless": mapless, "FOKD": student}, config, args.val_data)


if __name__ == "__main__":
    main()
