"""Do the paper's claims hold? Ratios of median errors between pairs of methods, from the experiments' tables."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from station.bench.experiments import PAPER
from station.bench.results import ExperimentResult
from station.bench.tables import fmt_cell

#: every simulated experiment the claims look at
ALL_SIMULATED = (*PAPER, "fast", "realistic")
#: (claim, first method, second method, experiments): the claim holds where the first has the lower errors
PAIRS = (
    ("CHESS better than linear interpolation, both at the true offset (the recovery alone)",
     "chess-true", "chess-linear-true", PAPER),
    ("CHESS better than linear interpolation, 10x faster motion", "chess", "chess-linear", ("fast",)),
    ("CHESS better than linear interpolation, 10x faster motion, at the true offset",
     "chess-true", "chess-linear-true", ("fast",)),
    ("`refined` against CHESS at the true offset, 10x faster motion", "refined", "chess-true", ("fast",)),
    ("The project's best (`refined`) against CHESS as published, paper experiments", "refined", "chess", PAPER),
    ("`refined` against CHESS at station rates", "refined", "chess", ("realistic",)),
    ("`ethz` baseline against CHESS, all simulations", "ethz", "chess", ALL_SIMULATED),
    ("`refined` against the same solver fed the true offset, all simulations", "refined", "true-offset",
     ALL_SIMULATED),
)  # fmt: skip


def ratio_summary(results: dict[str, ExperimentResult], num: str, den: str, names: Sequence[str]) -> dict[str, Any]:
    """Per-setting ratios of median errors ``num / den`` (rotation and translation) over the given experiments."""
    rot, trans = [], []
    for n in names:
        if n not in results or num not in results[n].methods or den not in results[n].methods:
            continue
        res = results[n]
        rot += list(res.medians(num, "rot_deg") / res.medians(den, "rot_deg"))
        trans += list(res.medians(num, "trans_mm") / res.medians(den, "trans_mm"))
    r, t = np.asarray(rot), np.asarray(trans)
    r, t = r[np.isfinite(r)], t[np.isfinite(t)]
    return {
        "settings": len(r),
        "rot_better": int(np.sum(r < 1.0)),
        "trans_better": int(np.sum(t < 1.0)),
        "rot_median": float(np.median(r)) if len(r) else float("nan"),
        "trans_median": float(np.median(t)) if len(t) else float("nan"),
        "rot_range": (float(r.min()), float(r.max())) if len(r) else (float("nan"),) * 2,
        "trans_range": (float(t.min()), float(t.max())) if len(t) else (float("nan"),) * 2,
    }


def claim_line(label: str, s: dict[str, Any], num: str, den: str) -> str:
    """One bullet: in how many settings ``num`` wins, and the ratio of medians ``num / den``."""
    if s["settings"] == 0:
        return f"- {label}: not measured in this run."
    return (
        f"- {label}: `{num}` has the lower median rotation error in {s['rot_better']} of {s['settings']} settings "
        f"and the lower median translation error in {s['trans_better']} of {s['settings']}; the ratio of medians "
        f"`{num}`/`{den}` is {s['rot_median']:.2f} for rotation (range {s['rot_range'][0]:.2f}–"
        f"{s['rot_range'][1]:.2f}) and {s['trans_median']:.2f} for translation (range {s['trans_range'][0]:.2f}–"
        f"{s['trans_range'][1]:.2f})."
    )


def _differing_rates(results: dict[str, ExperimentResult]) -> dict[str, ExperimentResult]:
    """The paper experiments' settings where the two streams' rates differ (every setting of noise and delay,
    interval > 3)."""
    sub: dict[str, ExperimentResult] = {}
    for n in PAPER:
        if n in results:
            res = results[n]
            keep = [i for i, s in enumerate(res.experiment.settings) if abs(s.hand_rate_hz - s.eye_rate_hz) > 1e-9]
            sub[n] = res.subset(keep)
    return sub


def _equal_rates_line(results: dict[str, ExperimentResult]) -> list[str]:
    """Batch against CHESS where the rates are equal (the interval experiment's first setting), if measured."""
    if "interval" not in results:
        return []
    res = results["interval"]
    eq = [i for i, s in enumerate(res.experiment.settings) if abs(s.hand_rate_hz - s.eye_rate_hz) < 1e-9]
    if not eq:
        return []
    i = eq[0]
    b_rot, b_tr = res.values["batch"]["rot_deg"][i], res.values["batch"]["trans_mm"][i]
    c_rot, c_tr = res.values["chess"]["rot_deg"][i], res.values["chess"]["trans_mm"][i]
    return [
        f"- With equal rates (interval 3 / 3) Batch reaches {fmt_cell(b_rot)} deg and {fmt_cell(b_tr)} mm "
        f"against CHESS's {fmt_cell(c_rot)} deg and {fmt_cell(c_tr)} mm."
    ]


def claims_section(results: dict[str, ExperimentResult]) -> str:
    """The claims, each with its numbers, from the simulated experiments in ``results``."""
    lines = ["Computed from the tables above (ratios < 1 favour the first method)."]
    lines.append(
        claim_line(
            "CHESS better than linear interpolation",
            ratio_summary(results, "chess", "chess-linear", PAPER),
            "chess",
            "chess-linear",
        )
    )
    lines.append(
        claim_line(
            "linear interpolation better than the probabilistic Batch method when the rates differ",
            ratio_summary(_differing_rates(results), "chess-linear", "batch", PAPER),
            "chess-linear",
            "batch",
        )
    )
    lines += _equal_rates_line(results)
    for label, num, den, names in PAIRS:
        lines.append(claim_line(label, ratio_summary(results, num, den, names), num, den))
    return "\n".join(lines)
