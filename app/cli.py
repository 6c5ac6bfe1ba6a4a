"""The ``magbias`` command line (docs/http.md, "Command line").

Each sub-command imports its implementation lazily so that ``magbias estimate`` and
``magbias simulate`` start fast and need no database.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any


def say(msg: str) -> None:
    """One line of the command's output (stdout, flushed at once)."""
    print(msg, flush=True)


def _warn(msg: str) -> None:
    """An error line of the command (stderr)."""
    print(msg, file=sys.stderr, flush=True)


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="magbias",
        description="Satellite magnetometer bias estimation service and tools.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_service_commands(sub)
    _add_offline_commands(sub)
    _add_simulate_command(sub)
    return p


def _add_service_commands(sub: Any) -> None:
    s = sub.add_parser("serve", help="run the HTTP API (with worker and scheduler by default)")
    s.add_argument("--host", default=None, help="bind address (default MAGBIAS_HOST, 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="port (default MAGBIAS_PORT, 8000)")
    s.add_argument("--no-worker", action="store_true", help="do not run the in-process job worker")
    s.add_argument("--no-scheduler", action="store_true", help="no in-process scheduler")
    s.add_argument("--no-migrate", action="store_true", help="do not apply migrations on start")
    s.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="N HTTP processes (the job worker and scheduler still run once)",
    )

    w = sub.add_parser("worker", help="run a job worker process")
    w.add_argument("--once", action="store_true", help="run at most one job, then exit")
    w.add_argument(
        "--concurrency",
        type=int,
        default=1,
        metavar="N",
        help="run N worker processes (about one per core; default 1)",
    )

    sc = sub.add_parser("scheduler", help="run the recalibration scheduler process")
    sc.add_argument("--once", action="store_true", help="enqueue due slots once, then exit")

    sub.add_parser("migrate", help="apply database migrations to MAGBIAS_DATABASE_URL")
    sub.add_parser("rebuild-current", help="recompute the stored current bias of every spacecraft")
    sub.add_parser(
        "rebuild-summaries", help="compute the series summaries of passes stored without them"
    )

    ak = sub.add_parser("apikey", help="manage API keys")
    aks = ak.add_subparsers(dest="apikey_command", required=True, metavar="ACTION")
    akc = aks.add_parser("create", help="create a key; prints it alone on the last line")
    akc.add_argument("--name", required=True)
    akc.add_argument("--role", required=True, choices=["viewer", "operator", "admin"])
    akc.add_argument(
        "--spacecraft", action="append", metavar="NAME", help="limit the key to it (repeatable)"
    )
    akr = aks.add_parser("revoke", help="revoke a key (the last admin key only with --force)")
    akr.add_argument("key_id", type=int, metavar="ID")
    akr.add_argument("--force", action="store_true", help="also revoke the last active admin key")


def _add_offline_commands(sub: Any) -> None:
    e = sub.add_parser("estimate", help="offline bias estimation from CSV passes (no database)")
    e.add_argument("passes", nargs="+", metavar="PASS.csv")
    e.add_argument(
        "--tle",
        default=None,
        metavar="TLE_FILE",
        help="TLE file (2 or 3 line sets) or CCSDS OMM file (JSON, XML or KVN); required "
        "unless --oem is given",
    )
    e.add_argument(
        "--oem",
        action="append",
        default=None,
        metavar="OEM_FILE",
        help="CCSDS OEM ephemeris (KVN or XML; repeatable): used where it covers a sample, in "
        "preference to the TLE (the passes' x..vz columns come first)",
    )
    e.add_argument(
        "--method",
        default=None,
        choices=["orbit_geometry", "twostep", "attitude_ls", "all"],
        help="estimator (default: the config's, else orbit_geometry)",
    )
    e.add_argument("--config", default=None, metavar="SPACECRAFT.json")
    for kind, what in (("kp", "Kp (3-hourly)"), ("dst", "Dst (hourly, nT)")):
        e.add_argument(
            f"--{kind}",
            default=None,
            metavar="FILE",
            help=f"{what} for estimation.selection: CSV time,value, "
            + ("or the GFZ Kp text file" if kind == "kp" else "or the Kyoto WDC Dst format"),
        )
    e.add_argument("--json", action="store_true", help="print the result as JSON on the last line")
    e.add_argument("--quiet", action="store_true", help="no progress output on stderr")

    x = sub.add_parser("export", help="write corrected samples to a CSV, JSON, Parquet or CDF file")
    x.add_argument("--spacecraft", required=True, metavar="NAME")
    x.add_argument("--from", dest="from_", default=None, metavar="T", help="ISO 8601 or Unix s")
    x.add_argument("--to", default=None, metavar="T", help="ISO 8601 or Unix seconds")
    x.add_argument("--format", required=True, choices=["csv", "json", "parquet", "cdf"])
    x.add_argument("--out", required=True, metavar="FILE")
    x.add_argument(
        "--bias",
        action="store_true",
        help="add per sample the total, on-board and residual bias (bias_*, ob_*, residual_*)",
    )


def _add_simulate_command(sub: Any) -> None:
    m = sub.add_parser("simulate", help="write synthetic telemetry (CSV + TLE + truth JSON)")
    m.add_argument("--out", required=True, metavar="DIR")
    m.add_argument("--hours", type=float, default=24.0)
    m.add_argument("--step", type=float, default=10.0, help="sample step in seconds")
    m.add_argument("--modes", default="earth", help="earth | sun | mixed")
    m.add_argument("--ep-hours", type=float, default=6.0, help="mixed: hours per EP block")
    m.add_argument("--sp-hours", type=float, default=2.0, help="mixed: hours per SP block")
    m.add_argument("--bias", default="1000,-800,600", help="BX,BY,BZ in nT (magnetometer frame)")
    m.add_argument("--drift", default="0,0,0", help="bias drift DX,DY,DZ in nT/day")
    m.add_argument("--drift2", default="0,0,0", help="quadratic drift in nT/day^2 (3 numbers)")
    m.add_argument(
        "--temperature-amplitude", type=float, default=0.0, help="sensor temperature cycle, K"
    )
    m.add_argument("--temperature-coeff", default="0,0,0", help="KX,KY,KZ in nT/K")
    m.add_argument("--battery-current", type=float, default=0.0, help="hk_battery_A amplitude, A")
    m.add_argument("--battery-coeff", default="0,0,0", help="KX,KY,KZ in nT/A")
    m.add_argument(
        "--mtq-current", action="store_true", help="write the torquer current as hk_mtq_A"
    )
    m.add_argument("--time-shift", type=float, default=0.0, help="time-tag shift dt, s")
    m.add_argument("--bias-sun", default=None, help="a different bias in sun mode: BX,BY,BZ nT")
    m.add_argument("--noise", type=float, default=10.0, help="white noise 1-sigma, nT")
    m.add_argument("--external", type=float, default=25.0, help="unmodelled external field, nT")
    m.add_argument("--jitter-deg", type=float, default=0.02, help="attitude jitter 1-sigma, deg")
    m.add_argument("--mtq-fraction", type=float, default=0.01, help="torquer-corrupted fraction")
    m.add_argument("--gap-fraction", type=float, default=0.0, help="fraction of time in data gaps")
    m.add_argument("--scale", default="0,0,0", help="scale-factor errors SX,SY,SZ (fraction)")
    m.add_argument("--altitude-km", type=float, default=685.0)
    m.add_argument("--inclination-deg", type=float, default=None, help="default: sun-synchronous")
    m.add_argument("--start", default="2026-03-20T00:00:00Z", help="UTC start time")
    m.add_argument("--quaternions", action="store_true", help="write qw..qz columns")
    m.add_argument("--ephemeris", action="store_true", help="write x..vz columns")
    m.add_argument("--mount", default=None, help="mount: 9 numbers, row-major")
    m.add_argument("--pass-hours", type=float, default=None, help="split into passes of H hours")
    m.add_argument("--seed", type=int, default=1)


def main(argv: Sequence[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    cmd = args.command
    if cmd == "serve":
        from app.server import serve

        if args.workers < 1:
            print("--workers must be at least 1", file=sys.stderr)
            return 2
        return serve(
            host=args.host,
            port=args.port,
            worker=not args.no_worker,
            scheduler=not args.no_scheduler,
            migrate=not args.no_migrate,
            say=say,
            workers=args.workers,
        )
    if cmd == "worker":
        from app.jobs.worker import run_worker_process

        if args.concurrency < 1:
            print("--concurrency must be at least 1", file=sys.stderr)
            return 2
        return run_worker_process(once=args.once, concurrency=args.concurrency)
    if cmd == "scheduler":
        from app.jobs.scheduler import run_scheduler_process

        return run_scheduler_process(once=args.once, say=say)
    if cmd == "migrate":
        from app.db.migrate import upgrade_head

        upgrade_head()
        print("database is at the latest migration")
        return 0
    if cmd == "rebuild-current":
        from app.services.current import rebuild_current_cli

        return rebuild_current_cli(say=say)
    if cmd == "rebuild-summaries":
        from app.services.summaries import rebuild_summaries_cli

        return rebuild_summaries_cli(say=say)
    if cmd == "apikey":
        from app.services.auth import create_api_key_cli, revoke_api_key_cli

        if args.apikey_command == "revoke":
            return revoke_api_key_cli(args.key_id, force=args.force, say=say, warn=_warn)
        return create_api_key_cli(
            name=args.name, role=args.role, say=say, spacecraft=args.spacecraft
        )
    if cmd == "estimate":
        from app.offline import estimate_command

        return estimate_command(args)
    if cmd == "export":
        from app.export_cli import export_command

        return export_command(args)
    if cmd == "simulate":
        from app.offline import simulate_command

        return simulate_command(args)
    raise AssertionError(cmd)


if __name__ == "__main__":
    sys.exit(main())
