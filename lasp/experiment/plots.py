"""The plots of `lasp experiment` (the paper's Fig. 4): scores against latency and rate."""

from __future__ import annotations

from pathlib import Path

from lasp.shared.compensation.registry import method_label

from .grid import LATENCY_AXES


def _series(result: dict, x_key: str) -> dict[str, list[tuple[float, dict]]]:
    """method -> [(x, method entry)] sorted by x, completed points only."""
    out: dict[str, list[tuple[float, dict]]] = {}
    for p in result["points"]:
        s = p.get("summary")
        if p["status"] != "ok" or not s or s.get(x_key) is None:
            continue
        for m in result["methods"]:
            e = s["methods"].get(m)
            if e:
                out.setdefault(m, []).append(
                    (
                        float(s[x_key]),
                        {**e, "offline_mAP": s["offline_mAP"], "offline_NDS": s["offline_NDS"]},
                    )
                )
    return {k: sorted(v, key=lambda t: t[0]) for k, v in out.items()}


def plot(result: dict, out: Path) -> list[Path]:
    """experiment.png, score_vs_fps.png and ratio.png in `out`."""
    # Imported here: the backend must be chosen before pyplot loads, and pyplot costs
    # a second that `--dry-run` and the grid checks never need (as in lasp.shared.scoring).
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = result["methods"]
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    markers = {m: "osD^vP*X"[i % 8] for i, m in enumerate(methods)}  # coinciding lines show
    written = []

    def lines(ax, series, key: str, offline_key: str | None) -> None:
        for m, pts in series.items():
            ax.plot(
                [x for x, _ in pts],
                [e[key] for _, e in pts],
                marker=markers[m],
                markersize=7 if markers[m] == "o" else 5,
                color=colours[m],
                label=method_label(m),
            )
        if offline_key:
            first = next(iter(series.values()), [])
            if first and all(e.get(offline_key) is not None for _, e in first):
                ax.plot(
                    [x for x, _ in first],
                    [e[offline_key] for _, e in first],
                    color="k",
                    linestyle=":",
                    marker="x",
                    label="offline",
                )
        ax.grid(alpha=0.3)

    x_key, x_label = LATENCY_AXES[result.get("plot_latency", "processing")]
    by_lat = _series(result, x_key)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, off, ylabel in (
        (axes[0], "online_mAP", "offline_mAP", "online mAP"),
        (axes[1], "online_NDS", "offline_NDS", "online NDS"),
        (axes[2], "ratio", None, "online / offline mAP"),
    ):
        lines(ax, by_lat, key, off)
        ax.set_xlabel(x_label)
        ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{result['name']}: streaming scores against {x_label[:-5]}", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "experiment.png", dpi=90)
    plt.close(fig)
    written.append(out / "experiment.png")

    by_fps = _series(result, "fps")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, off, ylabel in (
        (axes[0], "online_mAP", "offline_mAP", "online mAP"),
        (axes[1], "online_NDS", "offline_NDS", "online NDS"),
    ):
        lines(ax, by_fps, key, off)
        ax.set_xlabel("streaming frame rate (frames answered / s)")
        ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "score_vs_fps.png", dpi=90)
    plt.close(fig)
    written.append(out / "score_vs_fps.png")

    ok = [p for p in result["points"] if p["status"] == "ok" and p.get("summary")]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(ok) + 2), 3.6))
    width = 0.8 / max(1, len(methods))
    for i, m in enumerate(methods):
        ys = [(p["summary"]["methods"].get(m) or {}).get("ratio") for p in ok]
        ax.bar(
            [j + (i - (len(methods) - 1) / 2) * width for j in range(len(ok))],
            [y if y is not None else 0.0 for y in ys],
            width,
            label=method_label(m),
            color=colours[m],
        )
    ax.axhline(1.0, color="k", linewidth=0.8)
    ax.set_xticks(range(len(ok)), [f"{p['id']}\n{p['axes']['profile']}" for p in ok], fontsize=8)
    ax.set_ylabel("online / offline mAP")
    ax.set_title("Online / offline ratio per method")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ratio.png", dpi=90)
    plt.close(fig)
    written.append(out / "ratio.png")
    return written
