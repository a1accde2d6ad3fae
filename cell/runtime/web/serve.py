"""``paperbot serve``: the dashboard on uvicorn, with its token made or read first."""

from __future__ import annotations

import sys
from pathlib import Path

import uvicorn

from cell.runtime.rundir import RUN_FILE
from cell.runtime.web.app import create_app, is_loopback
from cell.runtime.web.token import load_or_make


def token_folder(roots: list[Path]) -> Path:
    """Where the token is kept: the first folder of runs (the parent of a run directory named itself)."""
    first = roots[0]
    return first.parent if (first / RUN_FILE).is_file() else first


def serve(roots: list[Path], host: str = "127.0.0.1", port: int = 8765) -> None:
    """Serve the dashboard of ``roots`` on ``host:port`` until Ctrl-C."""
    missing = [str(root) for root in roots if not root.is_dir()]
    if missing:
        raise FileNotFoundError(
            f"{', '.join(missing)}: no such directory (give run directories or folders of them)"
        )
    folder = token_folder(roots)
    token = load_or_make(folder)
    where = (
        f"kept in {token.path} (mode 0600)"
        if token.path
        else "kept in memory only: the folder cannot be written"
    )
    if token.made:
        print(f"token (shown once): {token.value}  ({where})", file=sys.stderr)
    else:
        print(f"token: {where}", file=sys.stderr)
    shown = f"[{host}]" if ":" in host else host
    print(
        f"paperbot dashboard on http://{shown}:{port}/ serving {', '.join(map(str, roots))}", file=sys.stderr
    )
    if not is_loopback(host):
        print(
            f"bound to {host}: other machines see the pages read-only; the controls need "
            f"http://{shown}:{port}/?token=TOKEN",
            file=sys.stderr,
            flush=True,
        )
    app = create_app(roots, token, bind_host=host)
    uvicorn.run(app, host=host, port=port, log_level="warning", timeout_graceful_shutdown=1)
