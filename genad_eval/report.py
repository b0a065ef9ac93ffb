"""Presenting scores: the paper-style console table, a Markdown report, the metrics JSON and plots."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from genad_data.atomic_io import write_bytes, write_json

HORIZONS = ("1s", "2s", "3s", "avg")


def _pct(v) -> str:
    return "   -  " if v is None or (isinstance(v, float) and np.isnan(v)) else f"{100 * v:6.2f}"


def _m(v) -> str:
    return "   -  " if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:6.2f}"


def planning_table(report: dict, headlines: dict[str, tuple[str, str]]) -> list[str]:
    """Rows per protocol: L2 (m) and collision (%) at 1/2/3 s and their mean, in the protocol's own convention."""
    lines = [f"{'protocol':12s} {'L2 conv.':8s} {'L2 1s':>6s} {'2s':>6s} {'3s':>6s} {'avg':>6s} | "
             f"{'Col conv.':9s} {'1s':>6s} {'2s':>6s} {'3s':>6s} {'avg':>6s} | samples"]
    for name, (l2_key, col_key) in headlines.items():
        plan = report.get(name, {}).get("planning")
        if not plan:
            continue
        l2 = " ".join(_m(plan.get(f"{l2_key}_{h}")) for h in HORIZONS)
        col = " ".join(_pct(plan.get(f"{col_key}_{h}")) for h in HORIZONS)
        lines.append(f"{name:12s} {l2_key[3:]:8s} {l2} | {col_key[10:]:9s} {col} | {plan.get('samples', 0)}")
    return lines


def console_report(report: dict, headlines: dict[str, tuple[str, str]]) -> str:
    """The whole report as text: planning table first, then motion, map and detection per protocol."""
    meta = report["meta"]
    out = [f"{meta.get('method', '?')} ({meta['frame']} frame): {meta['samples']} samples scored"
           + (f", {meta['missing']} missing" if meta.get("missing") else "")
           + (f"; not submitted: {', '.join(meta['not_submitted'])}" if meta.get("not_submitted") else "")]
    if any("planning" in report.get(n, {}) for n in headlines):
        out += ["", "Planning (L2 in m, collision in %)"] + planning_table(report, headlines)
    for name in headlines:
        sec = report.get(name, {})
        if "motion" in sec:
            m = sec["motion"]
            out.append(f"{name:12s} motion    " + "   ".join(
                f"{c}: EPA {m[c]['epa']:.3f} minADE {m[c]['min_ade']:.2f} minFDE {m[c]['min_fde']:.2f} "
                f"MR {m[c]['miss_rate']:.3f}" for c in ("car", "pedestrian") if c in m))
        if "map" in sec:
            mp = sec["map"]
            out.append(f"{name:12s} map AP    " + "  ".join(
                f"{c} {mp.get(f'ap.{c}.mean', float('nan')):.3f}" for c in ("divider", "ped_crossing", "boundary"))
                + f"  mAP {mp.get('map.mean', float('nan')):.3f}")
        if "detection" in sec:
            d = sec["detection"]
            out.append(f"{name:12s} detection mAP {d['map']:.4f}  NDS {d['nds']:.4f}")
    return "\n".join(out)


def markdown_report(report: dict, headlines: dict[str, tuple[str, str]]) -> str:
    """A Markdown version of the report (tables per section)."""
    meta = report["meta"]
    md = [f"# Scores: {meta.get('method', '?')}", "",
          f"Frame `{meta['frame']}`, {meta['samples']} samples scored, {meta.get('missing', 0)} missing; "
          f"submitted: {', '.join(meta['submitted']) or 'nothing'}.", ""]
    if any("planning" in report.get(n, {}) for n in headlines):
        md += ["## Planning", "", "| protocol | L2 convention | L2 1s | 2s | 3s | avg | collision convention | Col 1s (%) "
               "| 2s | 3s | avg | samples |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, (l2_key, col_key) in headlines.items():
            plan = report.get(name, {}).get("planning")
            if plan:
                md.append(f"| {name} | {l2_key} | " + " | ".join(_m(plan.get(f'{l2_key}_{h}')).strip() for h in HORIZONS)
                          + f" | {col_key} | " + " | ".join(_pct(plan.get(f'{col_key}_{h}')).strip() for h in HORIZONS)
                          + f" | {plan.get('samples', 0)} |")
        md.append("")
    for name in headlines:
        sec = report.get(name, {})
        for part in ("motion", "map", "detection"):
            if part in sec:
                md += [f"## {name}: {part}", "", "```", _flat(sec[part]), "```", ""]
    return "\n".join(md)


def _flat(d: dict, prefix: str = "") -> str:
    lines = []
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, (int, float)):
            lines.append(f"{prefix}{k} = {v:.6g}")
    return "\n".join(l for l in lines if l)


def write_metrics_json(path: Path, report: dict) -> None:
    write_json(path, _jsonable(report), compact=False)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and np.isnan(x):
        return None
    return x


def write_plots(folder: Path, report: dict, headlines: dict[str, tuple[str, str]]) -> list[Path]:
    """PNG plots: per-horizon L2 and collision per protocol, and PR curves of map and detection AP."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    written: list[Path] = []

    def save(fig, name: str) -> None:
        import io
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        write_bytes(folder / name, buf.getvalue())
        written.append(folder / name)

    horizons = np.array([1.0, 2.0, 3.0])
    if any("planning" in report.get(n, {}) for n in headlines):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        for name, (l2_key, col_key) in headlines.items():
            plan = report.get(name, {}).get("planning")
            if not plan:
                continue
            axes[0].plot(horizons, [plan[f"{l2_key}_{h}"] for h in HORIZONS[:3]], marker="o", label=f"{name} ({l2_key})")
            axes[1].plot(horizons, [100 * plan[f"{col_key}_{h}"] for h in HORIZONS[:3]], marker="o",
                         label=f"{name} ({col_key})")
        axes[0].set(xlabel="horizon T (s)", ylabel="L2 (m)", title="Planning L2 by horizon")
        axes[1].set(xlabel="horizon T (s)", ylabel="collision (%)", title="Collision rate by horizon")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        save(fig, "planning_per_horizon.png")
    for name in headlines:
        sec = report.get(name, {})
        for part, key in (("map", "_pr_curves"), ("detection", "_pr_curves")):
            curves = sec.get(part, {}).get(key)
            if not curves:
                continue
            fig, ax = plt.subplots(figsize=(5, 4))
            for label, (recall, precision) in curves.items():
                ax.plot(recall, precision, label=label)
            ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title=f"{name}: {part} PR curves")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            save(fig, f"{name}_{part}_pr.png")
    return written


def comparison_table(reports: dict[str, dict], protocols) -> str:
    """A Markdown table of several methods' reports: per protocol, L2 (m) and collision (%) at 1/2/3 s in the
    protocol's own convention, then detection mAP, map mAP and car EPA where the method submitted them."""
    from genad_eval.protocols import headline_keys

    heads = headline_keys(list(protocols))
    lines = ["| protocol | method | L2 1s | 2s | 3s | Col. 1s | 2s | 3s | det mAP | map mAP | EPA car |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    def cell(v, pct=False):
        if v is None or (isinstance(v, float) and np.isnan(v)):
            return "–"
        return f"{100 * v:.2f}" if pct else f"{v:.3f}" if not pct else ""

    for name, (l2_key, col_key) in heads.items():
        for method, report in reports.items():
            sec = report.get(name, {})
            plan = sec.get("planning", {})
            l2 = [cell(plan.get(f"{l2_key}_{h}")) for h in ("1s", "2s", "3s")]
            col = [cell(plan.get(f"{col_key}_{h}"), pct=True) for h in ("1s", "2s", "3s")]
            det = cell(sec["detection"]["map"]) if "detection" in sec else "–"
            mp = cell(sec["map"].get("map.mean")) if "map" in sec else "–"
            epa = cell(sec["motion"].get("car", {}).get("epa")) if "motion" in sec else "–"
            lines.append(f"| {name} ({l2_key[3:]}, {col_key[10:]}) | {method} | " + " | ".join(l2 + col)
                         + f" | {det} | {mp} | {epa} |")
    return "\n".join(lines)
