"""What a campaign reports: :func:`summarize` and :class:`CampaignResult` (its markdown,
its files and figures, reading a campaign folder back)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import write_text
from .records import TIMING_KEY, is_failed
from .store import META_FILE, RUNS_FILE, read_runs

__all__ = ["CampaignResult", "summarize"]


def _stats(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": math.nan, "median": math.nan, "p95": math.nan, "min": math.nan,
                "max": math.nan}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "min": float(a.min()), "max": float(a.max())}


def _failures_summary(failed: list[dict[str, Any]]) -> dict[str, Any]:
    failed = sorted(failed, key=lambda r: r["index"])
    return {"n_failed": len(failed),
            "failed_runs": [int(r["index"]) for r in failed],
            "failures": [{"index": int(r["index"]), "error_type": r.get("error_type", "?"),
                          "error_message": str(r.get("error_message", ""))[:300]}
                         for r in failed]}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate numbers over run records (JSON-compatible).

    Among them ``steps_without_guarantee`` (total over the runs) and
    ``runs_without_guarantee`` (runs with at least one step without the tube guarantee;
    records written before that was counted contribute 0).

    Failed records (``"failed": true``) are not in the statistics: ``n_runs`` counts the
    successful runs, ``n_failed``, ``failed_runs`` (indices) and ``failures`` (index, error
    type and message of each) the failed ones.

    Parameters
    ----------
    records : list of dict
        Run records.

    Returns
    -------
    dict
    """
    failed = [r for r in records if is_failed(r)]
    records = [r for r in records if not is_failed(r)]
    n = len(records)
    if n == 0:
        return {"n_runs": 0, **_failures_summary(failed)}

    def col(k: str) -> list[Any]:
        return [r[k] for r in records]

    sm, im = np.asarray(col("min_state_margin")), np.asarray(col("min_input_margin"))
    prem = [r for r in records if r["premises_held"]]
    rmse = np.asarray(col("tracking_rmse"), float)
    est = np.asarray(col("final_estimation_error"), float)
    no_guar = [int(r.get("steps_without_guarantee", 0)) for r in records]
    return {
        "n_runs": n,
        "variants": sorted({r["variant"] for r in records}),
        "state_violations": int(sum(col("state_violations"))),
        "runs_with_state_violation": int(sum(v > 0 for v in col("state_violations"))),
        "input_violations": int(sum(col("input_violations"))),
        "runs_with_input_violation": int(sum(v > 0 for v in col("input_violations"))),
        "min_state_margin": float(sm.min()),
        "worst_state_run": int(records[int(np.argmin(sm))]["index"]),
        "min_input_margin": float(im.min()),
        "worst_input_run": int(records[int(np.argmin(im))]["index"]),
        "fallbacks": int(sum(col("fallbacks"))),
        "runs_with_fallback": int(sum(v > 0 for v in col("fallbacks"))),
        "max_slack": float(np.max(col("max_slack"))),
        "steps_without_guarantee": int(sum(no_guar)),
        "runs_without_guarantee": int(sum(v > 0 for v in no_guar)),
        "recovery_steps": int(sum(r.get("recovery_steps", 0) for r in records)),
        "total_cost": _stats(col("total_cost")),
        "tracking_rmse_mean": rmse.mean(axis=0).tolist() if rmse.ndim == 2 else [],
        "final_estimation_error_mean": est.mean(axis=0).tolist() if est.ndim == 2 else [],
        "final_estimation_error_max": est.max(axis=0).tolist() if est.ndim == 2 else [],
        "runs_premises_held": len(prem),
        "runs_model_error_outside_W": int(sum(r["model_error_outside_W"] > 0
                                              for r in records)),
        "runs_outside_W_region": int(sum(bool(r["steps_outside_W_region"]) for r in records)),
        "max_w_excess": float(np.max(col("max_w_excess"))),
        "max_w_utilization": float(np.max(col("w_utilization"))),
        "violations_with_premises_held": int(sum(r["state_violations"] + r["input_violations"]
                                                 for r in prem)),
        "max_abs_x": np.max(np.asarray(col("max_abs_x"), float), axis=0).tolist(),
        "solve_time_p95_ms_median": float(np.median(
            [r[TIMING_KEY].get("solve_time_p95_ms", math.nan) for r in records])),
        "run_wall_s_median": float(np.median([r[TIMING_KEY]["wall_s"] for r in records])),
        **_failures_summary(failed),
    }


def _labels(stored: Any, default: list[str]) -> list[str]:
    """Stored names or units as strings; ``default`` when absent or of another length."""
    values = [] if stored is None else [str(v) for v in np.asarray(stored).ravel()]
    return values if len(values) == len(default) else default


def _strip_timing(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k != TIMING_KEY}


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """Records of every run (sorted by index) and their summary.

    Attributes
    ----------
    records : list of dict
        One JSON-compatible dict per run (see :func:`run_one`); ``record["timing"]`` holds
        the machine-dependent numbers, everything else is deterministic.
    summary : dict
        :func:`summarize` of the records plus the campaign's settings and wall times.
    worst : dict or None
        Trajectory of the run with the smallest state margin (arrays ``t, x, u, x_ref,
        u_ref, theta_hat, state_margin, input_margin``) and the sets ``X_lb/X_ub/U_lb/U_ub``.
    out_dir : Path or None
    config : dict
        The campaign's settings and seed.
    failures : list of dict
        The failed runs' records (``"failed": true``, ``error_type``, ``error_message``,
        ``traceback``; no metrics), sorted by index; not in ``records``. A call with the
        same ``out_dir`` retries them.
    beyond : list of dict
        Records saved in ``out_dir`` by an earlier, larger call (index >= this call's
        ``n_runs``): not in the statistics, but kept — :meth:`save` writes them back to
        ``runs.jsonl``, so no saved run is ever dropped.
    """

    records: list[dict[str, Any]]
    summary: dict[str, Any]
    worst: dict[str, Any] | None = None
    out_dir: Path | None = None
    config: dict[str, Any] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)
    beyond: list[dict[str, Any]] = field(default_factory=list)

    def outcomes(self) -> list[dict[str, Any]]:
        """The records without their timing: identical across backends and workers.

        Returns
        -------
        list of dict
        """
        return [_strip_timing(r) for r in self.records]

    def to_markdown(self) -> str:
        """The summary as a markdown table.

        Returns
        -------
        str
        """
        s = self.summary
        c = self.config or s.get("config", {})
        failed = s.get("failures", [])
        fail_lines = [f"- run {f['index']}: {f['error_type']}: {f['error_message']}"
                      for f in failed]
        if fail_lines:
            fail_lines = ["", f"## Failed runs ({len(failed)}; retried by the next call with "
                              f"the same out_dir)", "", *fail_lines]
        if s.get("n_beyond"):
            fail_lines += ["", f"{s['n_beyond']} more runs (index >= {s['n_requested']}) are "
                               f"saved in {RUNS_FILE} and kept; they are not in these "
                               f"statistics."]
        if not s.get("n_runs"):
            return "\n".join(["# Campaign", "", "no successful runs", *fail_lines]) + "\n"
        tc = s["total_cost"]

        def g(v: Any) -> str:
            if isinstance(v, float):
                return f"{v:.4g}"
            if isinstance(v, list):
                return "[" + ", ".join(g(x) for x in v) + "]"
            return str(v)

        rows = [
            ("runs", s["n_runs"] if not failed else
             f"{s['n_runs']} (and {len(failed)} failed, not in the statistics)"),
            ("variant / solver", f"{c.get('variant')} / {c.get('solver')}"),
            ("steps per run", c.get("n_steps")),
            ("state violations (steps / runs)",
             f"{s['state_violations']} / {s['runs_with_state_violation']}"),
            ("input violations (steps / runs)",
             f"{s['input_violations']} / {s['runs_with_input_violation']}"),
            ("smallest state margin (run)", f"{g(s['min_state_margin'])} ({s['worst_state_run']})"),
            ("smallest input margin (run)", f"{g(s['min_input_margin'])} ({s['worst_input_run']})"),
            ("fallbacks (steps / runs)", f"{s['fallbacks']} / {s['runs_with_fallback']}"),
            ("largest terminal slack", g(s["max_slack"])),
            ("steps without the tube guarantee (steps / runs)",
             f"{s.get('steps_without_guarantee', 0)} / {s.get('runs_without_guarantee', 0)}"),
            ("total cost mean / median / p95 / max",
             f"{g(tc['mean'])} / {g(tc['median'])} / {g(tc['p95'])} / {g(tc['max'])}"),
            ("tracking RMSE (mean per state)", g(s["tracking_rmse_mean"])),
            ("final |θ̂ − θ| mean / max", f"{g(s['final_estimation_error_mean'])} / "
                                          f"{g(s['final_estimation_error_max'])}"),
            ("runs with premises held", f"{s['runs_premises_held']} / {s['n_runs']}"),
            ("runs with model error outside W", s["runs_model_error_outside_W"]),
            ("largest |w − c_W| / radius of W", g(s["max_w_utilization"])),
            ("runs leaving the W region", s["runs_outside_W_region"]),
            ("violations in runs with premises held", s["violations_with_premises_held"]),
            ("largest |x| per state", g(s["max_abs_x"])),
            ("median wall time per run [s]", g(s["run_wall_s_median"])),
        ]
        if "wall_s" in s:
            rows.append(("campaign wall time [s] (computed runs)",
                         f"{g(s['wall_s'])} ({s.get('n_computed')})"))
        from ..plotting import markdown_table

        lines = ["# Campaign summary", "",
                 markdown_table(("quantity", "value"), rows).rstrip("\n")]
        lines += ["", f"seed {c.get('seed')}, θ drawn in the plant's box, disturbance "
                      f"scale {c.get('disturbance_scale')} of the slack of W, noise std "
                      f"{c.get('noise_std')}, x0 spread {c.get('x0_spread')}."]
        lines += fail_lines
        return "\n".join(lines) + "\n"

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``summary.md``, ``summary.json``, ``runs.jsonl`` and the figures.

        ``runs.jsonl`` is replaced atomically (written to a temporary file first) by the
        successful, the failed and the :attr:`beyond` records, one line per run sorted
        by index.

        Parameters
        ----------
        directory : str or os.PathLike
            The folder (created if missing).

        Returns
        -------
        Path
            The folder.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        every = self.records + self.failures + self.beyond
        write_text(out / RUNS_FILE, "".join(
            json.dumps(r) + "\n" for r in sorted(every, key=lambda r: r["index"])))
        (out / "summary.md").write_text(self.to_markdown(), encoding="utf-8")
        (out / "summary.json").write_text(
            json.dumps({"summary": self.summary, "config": self.config}, indent=2),
            encoding="utf-8")
        if self.records:
            self._plots(out)
        if self.worst is not None:
            np.savez_compressed(out / "worst_trajectory.npz",
                                **{k: np.asarray(v) for k, v in self.worst.items()})
        return out

    def _plots(self, out: Path) -> None:
        from matplotlib.figure import Figure
        from matplotlib.ticker import MaxNLocator

        recs = self.records
        label = self.config.get("variant", "")
        fig = Figure(figsize=(5, 3.5), layout="constrained")
        ax = fig.add_subplot()
        ax.hist([r["total_cost"] for r in recs], bins=min(40, max(5, len(recs) // 5)))
        ax.set_xlabel("closed-loop cost Σ ℓ(x, u) [–]")
        ax.set_ylabel("runs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"{label}: cost over {len(recs)} runs")
        fig.savefig(out / "hist_cost.png", dpi=120)

        fig = Figure(figsize=(9, 3.5), layout="constrained")
        for j, (key, name, S) in enumerate((("min_state_margin", "state", "X"),
                                            ("min_input_margin", "input", "U"))):
            ax = fig.add_subplot(1, 2, j + 1)
            ax.hist([r[key] for r in recs], bins=min(40, max(5, len(recs) // 5)))
            ax.axvline(0.0, color="r", lw=1)
            ax.set_xlabel(f"smallest {name} margin over the run [units of {S}'s rows]")
            ax.set_ylabel("runs")
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle(f"{label}: constraint margins (< 0 = violated)")
        fig.savefig(out / "hist_margins.png", dpi=120)

        w = self.worst
        if w is None:
            return
        from ..plotting import axis_label

        x, u, t = np.asarray(w["x"]), np.asarray(w["u"]), np.asarray(w["t"])
        nx, nu = x.shape[1], u.shape[1]
        # Files written before the names (or units) were stored fall back to x_i, u_i
        # (unitless).
        # A plant without units (Plant.from_continuous without state_units, as in the
        # README's pendulum) stores empty arrays: unitless axes.
        sn = _labels(w.get("state_names"), [f"x{i + 1}" for i in range(nx)])
        un = _labels(w.get("input_names"), [f"u{j + 1}" for j in range(nu)])
        su = _labels(w.get("state_units"), [""] * nx)
        uu = _labels(w.get("input_units"), [""] * nu)
        fig = Figure(figsize=(10, 2.2 * ((nx + nu + 1) // 2)), layout="constrained")
        for i in range(nx + nu):
            ax = fig.add_subplot((nx + nu + 1) // 2, 2, i + 1)
            if i < nx:
                ax.plot(t, x[:, i], label="state x (worst run)")
                ax.plot(t, np.asarray(w["x_ref"])[:, i], "k--", lw=0.8, label="reference x_r")
                lb, ub, ylab, what = w["X_lb"][i], w["X_ub"][i], axis_label(sn[i], su[i]), "X"
            else:
                j = i - nx
                ax.step(t[:-1], u[:, j], where="post", label="input u (worst run)")
                lb, ub, ylab, what = w["U_lb"][j], w["U_ub"][j], axis_label(un[j], uu[j]), "U"
            first = True
            for b in (lb, ub):
                if np.isfinite(b):
                    ax.axhline(b, color="r", lw=0.8,
                               label=f"bounds of {what}" if first else "_bound")
                    first = False
            ax.set_ylabel(ylab)
            ax.set_xlabel("t [s]")
            if i in (0, nx):
                ax.legend(loc="best", fontsize=8)
        fig.suptitle(f"{label}: worst run {int(w['index'])} (smallest state margin "
                     f"{float(np.min(w['state_margin'])):.4g})")
        fig.savefig(out / "worst_trajectory.png", dpi=120)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> CampaignResult:
        """Read a campaign directory (``runs.jsonl`` and, if present, the worst run).

        Parameters
        ----------
        directory : str or os.PathLike
            A folder written by :meth:`save` or by :func:`~lbnmpc.campaign.campaign`.

        Returns
        -------
        CampaignResult
        """
        d = Path(directory)
        runs = read_runs(d / RUNS_FILE)
        meta = json.loads((d / META_FILE).read_text()) if (d / META_FILE).exists() else {}
        worst = None
        if (d / "worst_trajectory.npz").exists():
            with np.load(d / "worst_trajectory.npz") as z:
                worst = {k: z[k] for k in z.files}
        recs = [runs[i] for i in sorted(runs) if not is_failed(runs[i])]
        failures = [runs[i] for i in sorted(runs) if is_failed(runs[i])]
        summary = summarize(recs + failures)
        if worst is not None and int(worst["index"]) != summary.get("worst_state_run"):
            worst = None  # saved before more runs were appended
        config = dict(meta.get("config", {}))
        if "seed" in meta:
            config["seed"] = meta["seed"]
        return cls(records=recs, summary=summary, worst=worst, out_dir=d, config=config,
                   failures=failures)

    def _repr_html_(self) -> str:
        """Jupyter's rich display: the summary's key numbers (see
        :func:`lbnmpc.campaign.display.campaign_html`); ``repr`` is unchanged."""
        from .display import campaign_html

        return campaign_html(self)
