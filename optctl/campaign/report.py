"""A campaign's table, summary and report, gathered from its sample files.

- ``samples.csv``: one row per sample x controller — ``sample``, ``noise_seed``, the
  sampled parameters (``section.key``), ``controller``, ``status`` (``ok`` / ``failed``),
  ``diverged``, ``reason``, then every metric (empty when absent or not finite). CSV
  through the standard library, not Parquet: the rows are a few hundred to a few
  thousand scalars, every tool (pandas, R, a spreadsheet) reads CSV, and Parquet would
  add ``pyarrow`` (~100 MB) to the package's dependencies. Floats are written with
  ``repr`` (shortest round-trip form), so a rerun of the same campaign gives the same
  bytes.
- ``summary.json``: per controller ``n_samples``, ``n_converged``,
  ``fraction_converged`` (not diverged and not failed, over all samples) and the 5 / 50
  / 95 percentiles of each metric over the converged rows.
- ``report.md`` with ``plots/``: per metric a histogram of each controller, per varied
  parameter the metrics against it (scatter), and the worst samples of each controller
  with the command that reruns one alone.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from optctl.fsutil import atomic_write_bytes, atomic_write_json, atomic_write_text

__all__ = ["table_rows", "write_table", "summarize", "write_outputs", "PERCENTILES", "N_WORST"]

PERCENTILES = (5, 50, 95)
N_WORST = 5


def _controllers(records: Sequence[Mapping[str, Any]], nominal: Mapping[str, Any] | None) -> list[str]:
    names: list[str] = list(nominal or {})
    for r in records:
        names += [c for c in r.get("controllers", {}) if c not in names]
    return names


def _metrics(records: Sequence[Mapping[str, Any]], nominal: Mapping[str, Any] | None) -> list[str]:
    """The metric columns: every metric of the samples, in the nominal run's order first.

    Only what some sample reports: the nominal run can carry metrics of how its gains
    were obtained (``robust_ok_tuning_seed`` when tuned or cached, absent when the gains
    were given), which would make the header of two campaigns with identical samples
    differ. Only when no sample has a metric (all failed) are the nominal run's used.
    """
    rows = [row for r in records for row in r.get("controllers", {}).values()]
    keys: list[str] = []
    for src in [*(nominal or {}).values(), *rows]:
        keys += [k for k in src if k not in keys and k not in ("diverged", "reason")]
    seen = {k for row in rows for k in row}
    return [k for k in keys if k in seen] if seen else keys


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (list, tuple)):
        return ";".join(_fmt(x) for x in v)
    f = float(v)
    return repr(f) if math.isfinite(f) else ""


def table_rows(spec, records: Sequence[Mapping[str, Any]],
               nominal: Mapping[str, Any] | None = None) -> tuple[list[str], list[list[str]]]:
    """``(header, rows)`` of ``samples.csv`` (a failed sample: one row per controller)."""
    params = [s.name for s in spec.specs()]
    ctrls = _controllers(records, nominal)
    metrics = _metrics(records, nominal)
    head = ["sample", "noise_seed", *params, "controller", "status", "diverged", "reason", *metrics]
    rows = []
    for r in sorted(records, key=lambda r: r["sample"]):
        base = [_fmt(r["sample"]), _fmt(r.get("noise_seed")), *(_fmt(r.get("params", {}).get(p)) for p in params)]
        for c in ctrls or ["-"]:
            row = r.get("controllers", {}).get(c)
            if r["status"] == "failed" or row is None:
                why = r.get("reason") or "controller missing from the sample's result"
                rows.append([*base, c, "failed", "", why, *([""] * len(metrics))])
                continue
            rows.append([*base, c, "ok", _fmt(bool(row.get("diverged"))), row.get("reason", ""),
                         *(_fmt(row.get(m)) for m in metrics)])
    return head, rows


def write_table(path: Path, head: list[str], rows: list[list[str]]) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    w.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def _converged(r: Mapping[str, Any], c: str) -> Mapping[str, Any] | None:
    row = r.get("controllers", {}).get(c)
    if r["status"] != "ok" or row is None or row.get("diverged"):
        return None
    return row


def summarize(spec, records: Sequence[Mapping[str, Any]], nominal: Mapping[str, Any] | None = None) -> dict:
    """``summary.json`` content (module docstring)."""
    ctrls = _controllers(records, nominal)
    metrics = _metrics(records, nominal)
    out: dict[str, Any] = {
        "experiment": spec.experiment, "rig": spec.rig_name, "rig_hash": spec.rig_hash, "vary": list(spec.vary),
        "seed": spec.seed, "duration_s": spec.duration_s, "samples": spec.samples,
        "samples_on_disk": len(records), "samples_failed": sum(r["status"] == "failed" for r in records),
        "complete": len(records) == spec.samples, "percentiles": list(PERCENTILES), "controllers": {},
        "nominal": nominal,
    }
    for c in ctrls:
        ok = [row for r in records if (row := _converged(r, c)) is not None]
        ms: dict[str, Any] = {}
        for m in metrics:
            v = np.array([row[m] for row in ok if isinstance(row.get(m), (int, float)) and row.get(m) is not None],
                         float)
            v = v[np.isfinite(v)]
            ms[m] = ({f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES} | {"n": int(v.size)}) if v.size \
                else {**{f"p{p}": None for p in PERCENTILES}, "n": 0}
        out["controllers"][c] = {"n_samples": len(records), "n_converged": len(ok),
                                 "fraction_converged": len(ok) / len(records) if records else None, "metrics": ms}
    return out


def _plots(out: Path, spec, records, ctrls: list[str], metrics: list[str]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pdir = out / "plots"
    pdir.mkdir(exist_ok=True)
    paths: list[Path] = []

    def save(fig, name: str) -> None:
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        paths.append(atomic_write_bytes(pdir / name, buf.getvalue()))

    def values(c: str, m: str, x: str | None = None):
        xs, ys = [], []
        for r in records:
            row = _converged(r, c)
            if row is None or not isinstance(row.get(m), (int, float)):
                continue
            if x is not None:
                xv = r.get("params", {}).get(x)
                if not isinstance(xv, (int, float)):
                    continue
                xs.append(float(xv))
            ys.append(float(row[m]))
        return np.array(xs), np.array(ys)

    for m in metrics:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        drawn = False
        for c in ctrls:
            _, y = values(c, m)
            if y.size:
                ax.hist(y, bins=min(30, max(5, y.size // 2)), histtype="step", lw=1.4, label=f"{c} (n={y.size})")
                drawn = True
        ax.set_xlabel(m)
        ax.set_ylabel("samples")
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize=7)
        ax.set_title(f"{spec.experiment}: {m} over {len(records)} samples (converged runs)", fontsize=9)
        save(fig, f"hist_{m}.png")
    for s in spec.specs():
        k = len(metrics)
        cols = min(3, max(k, 1))
        rows = max(1, math.ceil(k / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
        for j, m in enumerate(metrics):
            ax = axes[j // cols][j % cols]
            for c in ctrls:
                x, y = values(c, m, s.name)
                if y.size:
                    ax.plot(x, y, ".", ms=4, label=c)
            ax.set_xlabel(s.name, fontsize=8)
            ax.set_ylabel(m, fontsize=8)
            ax.grid(True, alpha=0.3)
        for j in range(k, rows * cols):
            axes[j // cols][j % cols].axis("off")
        if k:
            axes[0][0].legend(fontsize=6)
        fig.suptitle(f"{spec.experiment}: metrics vs {s.name}", fontsize=10)
        save(fig, f"scatter_{s.name}.png")
    return paths


def _worst(records, c: str, m: str) -> list[tuple[int, str]]:
    """``(sample, what)`` of the ``N_WORST`` worst samples of ``c`` by ``m`` (failed and diverged first)."""
    scored = []
    for r in records:
        row = r.get("controllers", {}).get(c)
        if r["status"] == "failed" or row is None:
            scored.append((2, math.inf, r["sample"], f"failed: {r.get('reason', '')}"))
        elif row.get("diverged"):
            scored.append((1, math.inf, r["sample"], f"diverged: {row.get('reason', '')}"))
        else:
            v = row.get(m)
            scored.append((0, -math.inf if v is None else float(v), r["sample"],
                           f"{m} = {'-' if v is None else format(float(v), '.4g')}"))
    scored.sort(key=lambda t: (-t[0], -t[1], t[2]))
    return [(s[2], s[3]) for s in scored[:N_WORST]]


def write_report(out: Path, spec, records, summary: Mapping[str, Any], plots: list[Path]) -> Path:
    """``report.md``: settings, summary table, plots and the worst samples with rerun commands."""
    ctrls = list(summary["controllers"])
    metrics = _metrics(records, summary.get("nominal"))
    lines = [f"# Campaign: {spec.experiment}", "",
             f"{len(records)} of {spec.samples} samples on disk ({summary['samples_failed']} failed), "
             f"duration {spec.duration_s:g} s, campaign seed {spec.seed}, nominal rig "
             f"{spec.rig_name or 'built-in plant'} ({(spec.rig_hash or '-')[:12]}).", "",
             ("Varied: " + ", ".join(f"`{v}`" for v in spec.vary) + "; every sample also draws its own noise seed."
              if spec.vary else "Varied: the noise seed only (nominal plant).") +
             " Gains: the nominal rig's, fixed for every sample.", "",
             "## Summary", "", "| controller | converged | " + " | ".join(
                 f"{m} p5 / p50 / p95" for m in metrics) + " |", "|---|---|" + "---|" * len(metrics)]
    for c, s in summary["controllers"].items():
        cells = []
        for m in metrics:
            q = s["metrics"].get(m, {})
            cells.append(" / ".join("-" if q.get(f"p{p}") is None else f"{q[f'p{p}']:.4g}" for p in PERCENTILES))
        frac = s["fraction_converged"]
        lines.append(f"| {c} | {s['n_converged']}/{s['n_samples']} ({'-' if frac is None else f'{frac:.0%}'}) | "
                     + " | ".join(cells) + " |")
    lines += ["", "## Histograms", ""]
    lines += [f"![{p.stem}](plots/{p.name})" for p in plots if p.name.startswith("hist_")]
    lines += ["", "## Metrics against the varied parameters", ""]
    lines += [f"![{p.stem}](plots/{p.name})" for p in plots if p.name.startswith("scatter_")] or ["(nothing varied)"]
    lines += ["", "## Worst samples", ""]
    m0 = metrics[0] if metrics else None
    params = [s.name for s in spec.specs()]
    by_index = {r["sample"]: r for r in records}
    for c in ctrls:
        if m0 is None:
            break
        lines += [f"### {c} (by {m0})", ""]
        for i, what in _worst(records, c, m0):
            r = by_index[i]
            pv = ", ".join(f"{p} = {_fmt(r.get('params', {}).get(p))}" for p in params)
            lines.append(f"- sample {i} (noise seed {r.get('noise_seed')}{', ' + pv if pv else ''}): {what}  ")
            lines.append(f"  `optctl run {spec.experiment} --campaign {out} --sample {i} --out {out}/sample-{i}`")
        lines.append("")
    return atomic_write_text(out / "report.md", "\n".join(lines) + "\n")


def write_outputs(out: Path, spec, records: Sequence[Mapping[str, Any]], nominal: Mapping[str, Any] | None,
                  report: bool = True) -> dict[str, Path]:
    """Write ``samples.csv``, ``summary.json`` and (``report``) ``report.md`` with plots."""
    head, rows = table_rows(spec, records, nominal)
    files = {"table": write_table(out / "samples.csv", head, rows)}
    summary = summarize(spec, records, nominal)
    files["summary"] = atomic_write_json(out / "summary.json", summary, indent=1)
    if report:
        ctrls = list(summary["controllers"])
        plots = _plots(out, spec, records, ctrls, _metrics(records, nominal))
        files["report"] = write_report(out, spec, records, summary, plots)
    return files
