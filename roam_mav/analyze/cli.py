"""``roam-mav analyze FLIGHT [--out DIR] [--json PATH] [--compare OTHER ...]``: FLIGHT a tlog, a PX4
ULog or an ArduPilot DataFlash .BIN (told by its first bytes)."""

from __future__ import annotations

import argparse
import base64
import html
import json
import os
import stat
import sys
from pathlib import Path

from roam_mav.logs import LogError

from .core import DEFAULT_CONVERGE_M, FlightAnalysis
from .fromlog import analyze_file
from .reader import TlogError


def _f(v, fmt="{:.3f}", unit=""):
    return "n/a" if v is None else fmt.format(v) + unit


def _ps(d, unit, fmt="{:.2f}"):
    if not d:
        return "n/a"
    return (
        f"median {fmt.format(d['median'])} {unit}, p99 {fmt.format(d['p99'])} {unit}, "
        f"max {fmt.format(d['max'])} {unit} (n={d['n']})"
    )


def summary_text(fa: FlightAnalysis, max_events: int = 40) -> str:
    L = []
    mb = fa.file_bytes / 1e6
    L.append(
        f"{fa.path}: {mb:.1f} MB, {fa.records} records, start {fa.start_utc or '?'}, "
        f"duration {_f(fa.duration_s, '{:.1f}', ' s')}"
        + ("" if fa.time_base == "log" else f" of vehicle time ({fa.duration_log_s:.1f} s of log time)")
    )
    if fa.skipped_regions:
        spans = ", ".join(f"offset {k['offset']} (+{k['length']} B: {k['reason']})" for k in fa.skipped[:5])
        more = "" if fa.skipped_regions <= 5 else f", ... ({fa.skipped_regions} regions)"
        L.append(f"  read: DAMAGED - skipped {fa.skipped_bytes} bytes: {spans}{more}")
    else:
        L.append("  read: all records intact")
    if fa.timestamp_repairs:
        L.append(
            f"  read: {len(fa.timestamp_repairs)} damaged timestamp(s), first at offset "
            f"{fa.timestamp_repairs[0]['offset']}"
        )
    v = fa.vehicle
    L.append(
        f"  vehicle: autopilot {v.get('autopilot_source') or 'not seen'}"
        f" (MAV_AUTOPILOT {v.get('autopilot')}, MAV_TYPE {v.get('type')}); "
        f"roam-mav service: {'present' if fa.service_present else 'absent'}; "
        f"SITL truth: {'present' if fa.sitl_truth_present else 'absent'}"
    )
    L.append(
        f"  trajectory: {fa.position_samples} samples ({fa.position_source or 'none'}), "
        f"{fa.attitude_samples} attitude; engaged {_f(fa.engaged_s, '{:.1f}', ' s')} "
        f"({fa.engaged_samples} samples; {fa.engaged_source})"
    )
    if fa.state_rate_hz is not None:
        L.append(
            f"  state stream: {fa.state_rate_hz:.2f} Hz, max gap {fa.state_max_gap_ms:.1f} ms"
            + ("" if fa.time_base == "log" else f" ({fa.state_max_gap_log_ms:.1f} ms of log time)")
        )
    if fa.npe_avg_m is not None:
        s = fa.npe_summary_m
        L.append(
            f"  tracking: NPE avg {fa.npe_avg_m:.4f} m, terminal {fa.npe_terminal_m:.4f} m, "
            f"median {s['median']:.4f}, p99 {s['p99']:.4f}, max {s['max']:.4f} m "
            f"(reference: {fa.reference_points} {fa.reference_source} points)"
        )
        r = fa.rmse_m
        L.append(
            "  tracking: RMSE "
            + (f"N {r['n']:.4f} E {r['e']:.4f} D {r['d']:.4f} total {r['total']:.4f} m" if r else "n/a")
            + f"; converged (< {fa.converge_threshold_m} m) after {_f(fa.time_to_converge_s, '{:.2f}', ' s')}"
        )
    else:
        L.append(f"  tracking: unavailable ({fa.unavailable.get('npe')})")
    if fa.live_npe_last_m is not None:
        L.append(f"  live NPE reported by the service (RM_NPE): mean while engaged "
                 f"{_f(fa.live_npe_avg_m, '{:.4f}', ' m')}, last {fa.live_npe_last_m:.4f} m")
    if fa.setpoints:
        types = ", ".join(f"{k} {n}" for k, n in fa.setpoint_types.items())
        L.append(
            f"  setpoints: {fa.setpoints} ({types}) at {_f(fa.setpoint_rate_hz, '{:.2f}', ' Hz')}, "
            f"max gap {_f(fa.setpoint_max_gap_ms, '{:.1f}', ' ms')}, "
            f"jitter (std) {_f(fa.setpoint_jitter_ms, '{:.2f}', ' ms')}, "
            f"{len(fa.setpoint_gaps)} gap(s) listed"
        )
    else:
        L.append("  setpoints: none in the log")
    L.append(f"  latency state->setpoint: {_ps(fa.latency_ms, 'ms')}")
    if fa.step_latency_us:
        L.append(f"  service step latency (RM_STEPUS): {_ps(fa.step_latency_us, 'us', '{:.0f}')}")
    if fa.solve_us:
        L.append(f"  solver: solve time {_ps(fa.solve_us, 'us', '{:.0f}')}")
        L.append(
            f"  solver: iterations {_ps(fa.iterations, '', '{:.1f}')}; warm start {fa.warm_start}; "
            f"QP status {fa.qp_status}"
        )
    if fa.observer_rmse:
        for ch, d in fa.observer_rmse.items():
            pc = ", ".join(f"{x:.4f}" for x in d["per_channel"])
            L.append(f"  observer RMSE {ch}: [{pc}] total {d['total']:.4f} (n={d['n']})")
    L.append(f"  events ({len(fa.events)}):")
    for e in fa.events[:max_events]:
        L.append(f"    {e['t_s']:10.3f} s  {e['type']:<10} {e['text']}")
    if len(fa.events) > max_events:
        L.append(f"    ... {len(fa.events) - max_events} more in the JSON")
    if fa.unavailable:
        L.append("  unavailable: " + "; ".join(f"{k}: {v}" for k, v in fa.unavailable.items()))
    for n in fa.notes:
        L.append(f"  note: {n}")
    return "\n".join(L)


COMPARE_ROWS = [
    ("duration (s)", "duration_s", "{:.1f}"),
    ("engaged (s)", "engaged_s", "{:.1f}"),
    ("NPE avg (m)", "npe_avg_m", "{:.4f}"),
    ("NPE terminal (m)", "npe_terminal_m", "{:.4f}"),
    ("live NPE avg (m)", "live_npe_avg_m", "{:.4f}"),
    ("RMSE total (m)", ("rmse_m", "total"), "{:.4f}"),
    ("time to converge (s)", "time_to_converge_s", "{:.2f}"),
    ("setpoint rate (Hz)", "setpoint_rate_hz", "{:.2f}"),
    ("max setpoint gap (ms)", "setpoint_max_gap_ms", "{:.1f}"),
    ("setpoint jitter (ms)", "setpoint_jitter_ms", "{:.2f}"),
    ("latency median (ms)", ("latency_ms", "median"), "{:.2f}"),
    ("solve median (us)", ("solve_us", "median"), "{:.0f}"),
    ("solve p99 (us)", ("solve_us", "p99"), "{:.0f}"),
    ("iterations median", ("iterations", "median"), "{:.1f}"),
    ("observer RMSE lin", ("observer_rmse", "lin", "total"), "{:.4f}"),
    ("observer RMSE ang", ("observer_rmse", "ang", "total"), "{:.4f}"),
    ("events", "events", None),
    ("skipped bytes", "skipped_bytes", "{:d}"),
]


def _get(fa, key):
    if isinstance(key, str):
        return getattr(fa, key)
    v = getattr(fa, key[0])
    for k in key[1:]:
        v = v.get(k) if isinstance(v, dict) else None
    return v


def compare_rows(flights) -> list[list[str]]:
    rows = [["", *[os.path.basename(f.path) for f in flights]]]
    for label, key, fmt in COMPARE_ROWS:
        cells = []
        for fa in flights:
            v = _get(fa, key)
            cells.append(str(len(v)) if fmt is None else ("n/a" if v is None else fmt.format(v)))
        rows.append([label, *cells])
    return rows


def compare_text(flights) -> str:
    rows = compare_rows(flights)
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)) for r in rows
    )


def _md_table(rows) -> str:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out)


def write_report(flights, figs: dict, out_dir: Path) -> tuple[Path, Path]:
    """report.md (links the PNGs) and report.html (self-contained: PNGs embedded)."""
    from .plots import FIGURES

    fa = flights[0]
    md = [f"# Flight analysis: {os.path.basename(fa.path)}", ""]
    md += ["```", summary_text(fa, max_events=25), "```", ""]
    if len(flights) > 1:
        md += ["## Comparison", "", _md_table(compare_rows(flights)), ""]
    md += ["## Figures", ""]
    hb = [
        f"<h1>Flight analysis: {html.escape(os.path.basename(fa.path))}</h1>",
        f"<pre>{html.escape(summary_text(fa, max_events=25))}</pre>",
    ]
    if len(flights) > 1:
        rows = compare_rows(flights)
        hb.append("<h2>Comparison</h2><table border=1 cellspacing=0 cellpadding=3>")
        hb += [
            "<tr>"
            + "".join(f"<{'th' if i == 0 else 'td'}>{html.escape(c)}</{'th' if i == 0 else 'td'}>" for c in r)
            + "</tr>"
            for i, r in enumerate(rows)
        ]
        hb.append("</table>")
    hb.append("<h2>Figures</h2>")
    for name, _fn, title in FIGURES:
        p = figs.get(name)
        if p is None:
            md += [f"- {title}: unavailable (not in the log)", ""]
            hb.append(f"<p><b>{html.escape(title)}</b>: unavailable (not in the log)</p>")
        else:
            md += [f"### {title}", "", f"![{title}]({Path(p).name})", ""]
            b64 = base64.b64encode(Path(p).read_bytes()).decode()
            hb.append(
                f"<h3>{html.escape(title)}</h3><img src='data:image/png;base64,{b64}' style='max-width:100%'>"
            )
    mdp = out_dir / "report.md"
    mdp.write_text("\n".join(md))
    hp = out_dir / "report.html"
    hp.write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>roam-mav flight analysis</title>"
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}pre{font-size:12px}</style>"
        "</head><body>" + "\n".join(hb) + "</body></html>"
    )
    return mdp, hp


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="roam-mav analyze",
        description="Analyse a flight log (tlog, PX4 ULog or ArduPilot DataFlash .BIN): tracking "
        "error, setpoint timing, solver and observer statistics, events.",
    )
    p.add_argument("tlog", metavar="LOG", help="the flight's log: a tlog (8-byte big-endian timestamp + raw "
                   "MAVLink packet), a PX4 ULog (.ulg) or an ArduPilot DataFlash log (.BIN)")
    p.add_argument("--out", metavar="DIR", help="write PNG figures and report.md / report.html here")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON ('-' for stdout)")
    p.add_argument(
        "--compare",
        metavar="OTHER",
        nargs="+",
        default=[],
        help="further logs to put side by side (table, overlaid plots)",
    )
    p.add_argument(
        "--converge-threshold",
        type=float,
        default=DEFAULT_CONVERGE_M,
        metavar="M",
        help=f"error bound for the time to converge (default {DEFAULT_CONVERGE_M} m)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary on stdout")
    return p


def _err(msg: str) -> int:
    print(f"roam-mav analyze: error: {msg}", file=sys.stderr)
    return 2


def _input_problem(p: str) -> str | None:
    """Why ``p`` cannot be read as a flight log without even opening it, or None."""
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return "no such file"
    except OSError as e:
        return f"cannot read it: {e.strerror}"
    if stat.S_ISDIR(st.st_mode):
        return "is a directory, not a flight log"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file (a FIFO, device or socket), not a flight log"
    return None


def _output_problem(flag: str, path: Path, is_dir: bool) -> str | None:
    """Why nothing can be written at ``path`` (``--out`` DIR or ``--json`` FILE), checked before
    the analysis (which can take seconds) by creating the directory and a file in it."""
    d = path if is_dir else path.parent
    if not is_dir and path.is_dir():
        return f"{flag} {path}: is a directory (give a file name)"
    probe = d / f".roam-mav-write-test-{os.getpid()}"
    try:
        d.mkdir(parents=True, exist_ok=True)
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        os.unlink(probe)
    except FileExistsError:
        return f"{flag} {path}: {d} is not a directory"
    except OSError as e:
        where = d if e.filename in (None, str(probe)) else e.filename
        return f"{flag} {path}: cannot write in {where}: {e.strerror or e}"
    return None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    paths = [args.tlog, *args.compare]
    for flag, value, is_dir in (("--out", args.out, True), ("--json", args.json, False)):
        if value and value != "-":
            problem = _output_problem(flag, Path(value), is_dir)
            if problem:
                return _err(problem)
    flights = []
    for p in paths:
        problem = _input_problem(p)
        if problem:
            return _err(f"{p}: {problem}")
        try:
            flights.append(
                analyze_file(
                    p,
                    converge_threshold_m=args.converge_threshold,
                    progress=False if args.no_progress else None,
                )
            )
        except (TlogError, LogError) as e:
            print(f"roam-mav analyze: error: {e}", file=sys.stderr)
            return 2
        except OSError as e:
            return _err(f"{p}: cannot read it: {e.strerror or e}")
    out = sys.stdout
    if args.json == "-":
        out = sys.stderr  # keep stdout clean for the JSON
    if not args.quiet:
        for fa in flights:
            print(summary_text(fa), file=out)
        if len(flights) > 1:
            print("\ncomparison:\n" + compare_text(flights), file=out)
    if args.out:
        from .plots import make_all

        od = Path(args.out)
        try:
            figs = make_all(flights, od)
            mdp, hp = write_report(flights, figs, od)
        except OSError as e:
            return _err(f"--out {od}: cannot write {e.filename or od}: {e.strerror or e}")
        if not args.quiet:
            done = [n for n, p in figs.items() if p is not None]
            print(f"figures: {', '.join(done) or 'none'} in {od}; report: {mdp.name}, {hp.name}", file=out)
    if args.json:
        d = flights[0].to_dict()
        if len(flights) > 1:
            d["compare"] = [f.to_dict() for f in flights[1:]]
        text = json.dumps(d, indent=2, allow_nan=False)
        if args.json == "-":
            print(text)
        else:
            try:
                Path(args.json).parent.mkdir(parents=True, exist_ok=True)
                Path(args.json).write_text(text + "\n")
            except OSError as e:
                return _err(f"--json {args.json}: cannot write {e.filename or args.json}: "
                            f"{e.strerror or e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
