"""``rlnav dashboard``: the REST API and web page (FastAPI on uvicorn), fed over Zenoh, kept in SQLite.

Binds 127.0.0.1:8000 by default. The bearer token for changing requests is made at first start, kept
in a file of mode 600 and printed once, unless it is given ($RLNAV_DASHBOARD_TOKEN or a token file). Ctrl-C (or SIGTERM) stops the server, the jobs it started,
the bus and the database writer, in that order, so every queued record is written.
"""

from __future__ import annotations

import sqlite3
import sys
import threading
from pathlib import Path

from pydantic import ValidationError

from rlnav.bus import Bus, add_bus_args
from rlnav.protocol import EvalResult
from rlnav.runtime import stop_on_signals
from services.dashboard import crud
from services.dashboard.auth import load_token
from services.dashboard.config import Settings
from services.dashboard.context import Context
from services.dashboard.db import Reader, Writer
from services.dashboard.ingest import Ingest
from services.dashboard.jobs import JobManager
from services.dashboard.live import LiveHub
from rlnav.log import log


def add_arguments(p) -> None:
    p.add_argument("--host", default=None, help="address to bind (default 127.0.0.1; $RLNAV_DASHBOARD_HOST)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default 8000; $RLNAV_DASHBOARD_PORT)")
    p.add_argument("--db", type=Path, default=None, help="SQLite file (default DATA_DIR/dashboard.sqlite)")
    p.add_argument("--data-dir", type=Path, default=None,
                   help="database, token, job logs (default ~/.local/share/rlnav; $RLNAV_DASHBOARD_DATA_DIR)")
    p.add_argument("--token-file", type=Path, default=None,
                   help="bearer token file, made if missing (default DATA_DIR/dashboard.token; $RLNAV_DASHBOARD_TOKEN_FILE; "
                        "or the token itself in $RLNAV_DASHBOARD_TOKEN)")
    add_bus_args(p, robot=False)


def settings_from_args(args) -> Settings:
    given = {k: v for k, v in {"host": args.host, "port": args.port, "db": args.db, "data_dir": args.data_dir,
                               "token_file": args.token_file, "connect": args.connect, "mode": args.mode,
                               "listen": args.listen or None,
                               "zenoh_config": getattr(args, "zenoh_config", None)}.items() if v is not None}
    return Settings(**given)


def build(settings: Settings):
    """Open the database (migrated), the bus and the jobs; returns (context, ingest, token, created, where
    the token is)."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    settings.db_path.parent.mkdir(parents=True, exist_ok=True)
    given = settings.token.get_secret_value() if settings.token else None
    token, created, where = load_token(given, settings.token_path, settings.token_file is not None)
    try:
        bus = Bus(connect=settings.endpoints, listen=settings.listen, mode=settings.mode,
                  config_file=settings.zenoh_config)
    except Exception as e:  # a Zenoh config it cannot use (a client waits for its router itself)
        raise RuntimeError(f"cannot open the Zenoh session ({', '.join(settings.endpoints)}): {e}") from None
    writer = Writer(settings.db_path, settings.writer_queue)
    reader = Reader(settings.db_path)
    live = LiveHub(settings.trail_points, settings.robot_timeout_s)

    def import_eval_file(eval_id: str, data: dict) -> None:
        ev = EvalResult.model_validate({**data, "eval_id": eval_id})
        writer.call(lambda c: crud.store_eval(c, ev))

    jobs = JobManager(writer, reader, settings.data_dir, settings.endpoints, settings.max_jobs, import_eval_file,
                      cwd=Path(__file__).resolve().parents[2], zenoh_config=settings.zenoh_config)
    ctx = Context(settings=settings, reader=reader, writer=writer, live=live, bus=bus, jobs=jobs)
    ingest = Ingest(bus, writer, live)
    return ctx, ingest, token, created, where


def run(args) -> int:
    import uvicorn

    from services.dashboard.app import create_app

    try:
        settings = settings_from_args(args)
        ctx, ingest, token, created, where = build(settings)
    except (ValidationError, PermissionError, ValueError, OSError, RuntimeError, sqlite3.Error) as e:
        print(f"rlnav dashboard: {e}", file=sys.stderr)
        return 2
    if created:
        print(f"[rlnav] dashboard token (printed once; kept in {settings.token_path}, mode 600):\n{token}", flush=True)
    else:
        log.info(f"dashboard token: in {where}")
    app = create_app(ctx, token)
    stop_estops = threading.Event()
    threading.Thread(target=ctx.repeat_estops, args=(stop_estops,), name="estop", daemon=True).start()

    class Server(uvicorn.Server):
        def handle_exit(self, sig, frame):
            app.state.stopping.set()   # end the live streams first, so shutdown does not wait on them
            super().handle_exit(sig, frame)

    server = Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning",
                                   access_log=False, timeout_graceful_shutdown=3))
    log.info(f"dashboard at http://{settings.host}:{settings.port} (db {settings.db_path}, "
             f"bus {', '.join(settings.endpoints)})")
    # uvicorn captures SIGINT/SIGTERM while it serves and raises them again when done: with our own
    # handlers installed first, that second delivery only sets an event, and the cleanup below runs.
    stop_on_signals()
    try:
        server.run()
    finally:
        app.state.stopping.set()
        stop_estops.set()
        ctx.jobs.close()
        ingest.close()
        ctx.bus.close()
        ctx.writer.close()
    return 0 if server.started else 1
