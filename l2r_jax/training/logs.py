"""What a run writes as it goes: ``metrics.csv`` and TensorBoard events (``RunLog``), the
learning curve and the progress bar."""

from __future__ import annotations

import csv
from pathlib import Path

from l2r_jax.agents import parallel
from l2r_jax.training.config import TrainConfig
from l2r_jax.training.system import append_system_record


class RunLog:
    """``metrics.csv`` (one row per epoch, fixed columns) and TensorBoard events of a run."""

    def __init__(self, run_dir: Path, columns: list[str], resume_step: int | None):
        from tensorboardX import SummaryWriter

        self.active = parallel.is_leader()
        if not self.active:
            return
        self.path = run_dir / "metrics.csv"
        self.columns = ["env_steps", "wall_s", *columns]
        rows = []
        if resume_step is not None and self.path.exists():
            text = self.path.read_text()
            complete = text[: text.rfind("\n") + 1]  # a run killed mid-write leaves a partial last line
            rows = [r for r in csv.DictReader(complete.splitlines()) if int(r["env_steps"]) <= resume_step]
        partial = self.path.with_suffix(".csv.part")  # rewritten without the rows after the checkpoint,
        with partial.open("w", newline="") as f:  # whole or not at all (a kill now keeps the old file)
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        partial.replace(self.path)
        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step)
        append_system_record(run_dir / "system.jsonl", resume_step or 0)

    def write(self, env_steps: int, wall_s: float, metrics: dict[str, float]):
        if not self.active:
            return
        row = {
            "env_steps": env_steps,
            "wall_s": f"{wall_s:.3f}",
            **{k: f"{v:.6g}" for k, v in metrics.items()},
        }
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.columns).writerow({k: row.get(k, "") for k in self.columns})
        for k, v in metrics.items():
            self.tb.add_scalar(k, v, env_steps)
        self.tb.flush()

    def close(self):
        if self.active:
            self.tb.close()


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    """The rows of ``run_dir/metrics.csv`` as floats (blank cells left out)."""
    with (Path(run_dir) / "metrics.csv").open() as f:
        return [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]


def plot_learning_curve(run_dir: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(run_dir)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, x_key, x_label in ((axes[0], "env_steps", "env steps"), (axes[1], "wall_s", "wall clock (s)")):
        evals = sorted(
            {k for r in rows for k in r if k.startswith("eval/distance_m_")},
            key=lambda k: int(k.split("_")[-1]),
        )
        for key, label in (
            ("train/distance_m", "training episodes"),
            *((k, f"eval, {k.split('_')[-1]} steps") for k in evals),
        ):
            pts = [(r[x_key], r[key]) for r in rows if key in r]
            if pts:
                ax.plot(*zip(*pts), marker="." if key.startswith("eval") else None, label=label)
        ax.set_xlabel(x_label)
        ax.set_ylabel("distance (m)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(run_dir.name)
    fig.tight_layout()
    fig.savefig(run_dir / "learning_curve.png", dpi=100)
    plt.close(fig)


def progress_bar(cfg: TrainConfig, total: int, done: int):
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=done,
        unit="step",
        unit_scale=True,
        disable=not cfg.progress or not parallel.is_leader(),
        dynamic_ncols=True,
        desc="env steps",
    )
