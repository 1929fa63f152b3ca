"""Evaluation distance against training wall clock, several runs on one figure.

    python benchmarks/plot_runs.py --out curves.png RUN_DIR [RUN_DIR ...] [--episode-steps 500 1000]

Reads each run's ``metrics.csv`` (``l2r_jax.training.loop``) and draws, per evaluation episode
length, the mean evaluation distance (m) against wall time (s, compiling included), one line
per run labelled by its folder name, with the report's best DDPG result (7.34 m) for reference.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from l2r_jax.training import logs

REPORT_BEST_M = 7.34  # the report's DDPG, 500-step test episode, after 4M env steps


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--episode-steps", type=int, nargs="+", default=[500, 1000])
    args = p.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(args.episode_steps), figsize=(6 * len(args.episode_steps), 4.2), squeeze=False
    )
    for ax, steps in zip(axes[0], args.episode_steps):
        key = f"eval/distance_m_{steps}"
        for i, run in enumerate(args.runs):
            pts = [(r["wall_s"], r[key]) for r in logs.read_metrics(run) if key in r]
            if not pts:
                raise SystemExit(f"{run}/metrics.csv has no {key} column")
            # matplotlib's 10 colours, then again dashed, so that no two runs look alike
            ax.plot(
                *zip(*pts), marker=".", color=f"C{i % 10}", ls=("-", "--", ":")[i // 10 % 3], label=run.name
            )
        ax.axhline(REPORT_BEST_M, color="k", ls="--", lw=0.8, label="report's best DDPG (7.34 m)")
        ax.set(
            xlabel="training wall clock (s)",
            ylabel="mean distance (m)",
            title=f"{steps}-step evaluation episodes",
        )
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
