"""Regenerate the paper-comparison figures in docs/figures/: desired vs measured forces per mode.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/paper_figures.py [--plant ideal|realistic] [SCENARIO ...]

``--plant`` runs every scenario on that plant preset of the robot config (``model_error.preset``,
the scenario's other model-error keys kept) and writes ``docs/figures/<scenario>_<plant>.png``;
without it, the scenario's own plant and ``docs/figures/<scenario>.png``. ``make figures`` runs
both plants and Fig. 5's sweep.

Each figure runs a shipped scenario in the modes the paper compares and plots, per effector, the
desired (dashed) and measured (solid) force component named in FIGURES. Prints a JSON line per run
with its tracking figures. ``torso_pushes`` (Fig. 5, a Kd sweep) has its own figure:
``bench/bench_damping.py --plot docs/figures/torso_pushes.png``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from seiko_teleop.controller import load_robot  # noqa: E402
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures"
COMPONENTS = {"fx": 0, "fy": 1, "fz": 2}

# scenario → (modes, [(effector, component)], the paper's result it reproduces)
FIGURES: dict[str, tuple[tuple[str, ...], list[tuple[str, str]], str]] = {
    "inconsistent_reference": (("seiko", "admittance"), [("left_foot", "fz"), ("right_foot", "fz")],
                               "Fig. S1: SEIKO converges to ≈460/460 N within ~5 s by shifting the CoM; "
                               "effector admittance drives one foot to 0 N and falls."),
    "hand_support_disturbance": (("seiko", "admittance"), [("right_hand", "fz"), ("right_hand", "fx")],
                                 "Fig. S2: with 200 N on the torso SEIKO returns to the hand target in ~10 s; "
                                 "admittance keeps a 15–25 N error."),
    "wall_push": (("seiko", "open_loop"), [("left_hand", "fz"), ("left_foot", "fx")],
                  "Fig. 3: 40 → 50 → 75 → 27 N; with the controller 3–7 N error at 75 N, without ~30–40 N."),
    "contact_switch": (("seiko", "open_loop"), [("right_foot", "fz"), ("left_foot", "fz")],
                       "Fig. 4: with the controller the right-foot force follows the ramp to 0; "
                       "without it stays ~300 N until lift-off, then drops at once."),
    "far_reach_payload": (("seiko",), [("left_foot", "fz"), ("right_foot", "fz")],
                          "Fig. 6: reach to the limit, then an unmodelled load; no fall, CoP at the 4 cm edge."),
    "step_up": (("seiko",), [("left_foot", "fz"), ("right_foot", "fz")],
                "Stairs: a hand-supported 15 cm step-up succeeds."),
}


def on_plant(scenario, plant: str | None):
    """``scenario`` with its model error's preset replaced by ``plant`` (None: unchanged)."""
    if plant is None:
        return scenario
    from seiko_teleop.sim import ModelError

    keys = scenario.model_error.model_dump(exclude_unset=True) if scenario.model_error else {}
    return scenario.model_copy(update={"model_error": ModelError.model_validate({**keys, "preset": plant})})


def run(name: str, mode: str, plant: str | None = None) -> ScenarioRunner:
    """Run ``name`` with ``mode`` (see :meth:`server.scenario.Scenario.with_controller`) on ``plant``."""
    runner = ScenarioRunner(on_plant(load_scenario(name), plant).with_controller(mode), robot=load_robot())
    runner.metrics_at_end = runner.run()
    return runner


def figure(name: str, plant: str | None = None) -> dict:
    modes, panels, caption = FIGURES[name]
    runs = {mode: run(name, mode, plant) for mode in modes}
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.6 * len(panels)), sharex=True, squeeze=False)
    summary = {}
    for ax, (effector, comp) in zip(axes[:, 0], panels):
        for i, (mode, r) in enumerate(runs.items()):
            sl = r.pipeline.control.slices[effector]
            t = (np.arange(r.tick) + 1) * r.robot.dt
            k = COMPONENTS[comp]
            color = f"C{i}"
            ax.plot(t, r.measured_log[: r.tick, sl][:, k], color=color, lw=1.2, label=f"{mode} measured")
            ax.plot(t, r.desired_log[: r.tick, sl][:, k], color=color, lw=1.0, ls="--", label=f"{mode} desired")
            m = r.metrics_at_end
            if m["fell"]:
                ax.axvline(m["fall_time_s"], color=color, lw=0.8, ls=":")
        ax.set_ylabel(f"{effector} {comp} (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="best")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{name}{f' ({plant} plant)' if plant else ''}\n{caption}", fontsize=9)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / (f"{name}_{plant}.png" if plant else f"{name}.png"), dpi=110)
    plt.close(fig)
    for mode, r in runs.items():
        m = r.metrics_at_end
        summary[mode] = {"fell": m["fell"], "fall_time_s": m["fall_time_s"], "rtf": round(m["realtime_factor"], 2),
                         "normal_error_rms_last_window": {e: round(c.get("normal_force_error_rms", 0.0), 2)
                                                          for e, c in m["contacts"].items()}}
    return summary


def main(argv: list[str]) -> int:
    plant = None
    if argv[:1] == ["--plant"]:
        if len(argv) < 2:
            raise SystemExit("--plant: give a preset of the robot config (ideal, realistic)")
        plant, argv = argv[1], argv[2:]
    unknown = [n for n in argv if n not in FIGURES]
    if unknown:
        raise SystemExit(f"unknown scenario(s) {', '.join(unknown)}; known: {', '.join(FIGURES)}")
    for name in argv or list(FIGURES):
        print(json.dumps({"scenario": name, "plant": plant or "(scenario's)", **figure(name, plant)}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
