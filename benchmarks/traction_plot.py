"""Traction traces of both filters on ANYmal's real twists -> docs/img/traction_traces.png.

Data: the Wild Visual Navigation authors' release (`leggedrobotics/wild_visual_navigation`,
assets/, MIT License, (c) 2022-2024 ETH Zurich, Matias Mattamala, Jonas Frey).

    .venv/bin/python benchmarks/traction_plot.py [--assets DIR] [--out PNG]

Prints a steadiness table: std of tau and of its first difference per window, both filters.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wvn_builtins.scores.traction import TractionScore  # noqa: E402
from wvn_plugins.core.geometry import Pose  # noqa: E402
from wvn_plugins.core.types import RobotState  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ASSETS = Path(__file__).resolve().parent.parent / "tests" / "data" / "wvn_assets"  # WVN release assets, MIT
FILTERS = {"per_sample": "per-sample (release)", "time_aware": "time-aware (default)"}
WINDOWS = {"tracking": (2, 8), "stuck": (20, 25), "stuck again": (30, 34)}


def read_twist(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", skip_header=1, dtype=np.float64)
    return data[:, 0] + data[:, 1] * 1e-9, data[:, 2:4]


def anymal_states(assets: Path) -> list[RobotState]:
    """Measured and commanded twists as one time-ordered stream; t from the first measurement."""
    t_meas, v_meas = read_twist(assets / "current_robot_twist_short.csv")
    t_cmd, v_cmd = read_twist(assets / "desired_robot_twist_short.csv")
    t0, pose = t_meas[0], Pose.identity()
    samples = [(t - t0, 1, RobotState(t - t0, pose, v=tuple(v))) for t, v in zip(t_meas, v_meas)]
    samples += [(t - t0, 0, RobotState(t - t0, cmd=tuple(v))) for t, v in zip(t_cmd, v_cmd)]
    return [s for *_, s in sorted(samples, key=lambda s: s[:2])]


def traces(states: list[RobotState]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for kind in FILTERS:
        score = TractionScore(TractionScore.Params(filter=kind))
        scored = [s for state in states for s in score.update(state)] + score.flush()
        out[kind] = np.array([s.t for s in scored]), np.array([s.tau for s in scored])
    return out


def steadiness(results) -> list[dict]:
    rows = []
    for kind, (t, tau) in results.items():
        for window, (a, b) in WINDOWS.items():
            w = (t >= a) & (t <= b)
            rows.append({
                "filter": kind, "window": f"{window} [{a}, {b}] s", "median_tau": float(np.median(tau[w])),
                "std_tau": float(tau[w].std()), "std_dtau": float(np.diff(tau[w]).std()),
            })
    return rows


def plot(results, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    for (kind, (t, tau)), width in zip(results.items(), (0.6, 1.6)):
        ax.plot(t, tau, lw=width, label=FILTERS[kind])
    for a, b in WINDOWS.values():
        ax.axvspan(a, b, color="0.9", zorder=0)
    ax.set(xlabel="time [s]", ylabel="traction score tau", ylim=(-0.02, 1.02), xlim=(t[0], t[-1]))
    ax.set_title("ANYmal, 46 s, measured vs commanded twist at ~400 Hz (shaded: windows of the steadiness table)")
    ax.legend(loc="lower left")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(assets: Path = ASSETS, out: Path = ROOT / "docs/img/traction_traces.png") -> list[dict]:
    results = traces(anymal_states(assets))
    plot(results, out)
    return steadiness(results)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", type=Path, default=ASSETS)
    parser.add_argument("--out", type=Path, default=ROOT / "docs/img/traction_traces.png")
    args = parser.parse_args()
    print(f"{'filter':<11} {'window':<24} {'median tau':>10} {'std tau':>8} {'std dtau':>9}")
    for row in main(args.assets, args.out):
        print(f"{row['filter']:<11} {row['window']:<24} {row['median_tau']:>10.3f} {row['std_tau']:>8.4f} {row['std_dtau']:>9.5f}")
    print(f"wrote {args.out}")
