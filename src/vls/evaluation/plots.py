"""Figures of a steering run: how reward, ESS, batch spread and guidance evolve over the levels.

matplotlib is an optional dependency (`pip install 'vls[plot]'`).
"""

from __future__ import annotations

from pathlib import Path

from vls.steering import SteeringResult


def plot_trace(result: SteeringResult, path: str | Path, title: str = "steering trace") -> Path:
    """Write a 4-panel PNG of `result.trace_dict()`: rewards, ESS and resampling, spread, |g|."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise RuntimeError("plotting needs matplotlib: pip install 'vls[plot]'") from e
    tr = result.trace_dict()
    if not tr:
        raise ValueError("the result has no trace to plot")
    steps = tr["step"]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    ax = axes[0, 0]
    ax.fill_between(steps, tr["reward_min"], tr["reward_max"], alpha=0.3, label="min-max")
    ax.plot(steps, tr["reward_mean"], marker="o", label="mean")
    ax.set(ylabel="R(x0_hat)", ylim=(-0.02, 1.02), title="reward of the predicted chunk")
    ax.legend(loc="lower right")
    ax = axes[0, 1]
    ax.plot(steps, tr["ess"], marker="o")
    hits = [s for s, r in zip(steps, tr["resampled"], strict=True) if r]
    ax.scatter(hits, [tr["ess"][s] for s in hits], color="red", zorder=3, label="resampled")
    ax.set(ylabel="ESS", ylim=(0, result.particles.shape[0] * 1.05), title="FK effective size")
    ax.legend(loc="lower left")
    ax = axes[1, 0]
    ax.plot(steps, tr["spread"], marker="o")
    rep = [s for s, r in zip(steps, tr["repelled"], strict=True) if r]
    if rep:
        ax.axvspan(min(rep) - 0.5, max(rep) + 0.5, alpha=0.15, color="green", label="repulsion")
        ax.legend()
    ax.set(xlabel="denoising level", ylabel="mean pairwise RMS distance", title="batch spread")
    ax = axes[1, 1]
    ax.bar(steps, tr["grad_rms"])
    ax.set(xlabel="denoising level", ylabel="raw RMS of dR/dx", yscale="log",
           title="reward gradient (before normalisation)")
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
