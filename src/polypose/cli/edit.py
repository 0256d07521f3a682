"""``polypose edit``: the browser editor."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ..errors import PolyposeError

if TYPE_CHECKING:
    pass
from .common import app, console


@app.command()
def edit(
    input_path: Annotated[Path, typer.Argument(metavar="INPUT",
                                               help="a video, a session folder (videos + calibration) or a "
                                                    "reconstruction.json")],
    host: Annotated[str, typer.Option(help="interface to serve on; other than loopback, a token is required")]
    = "127.0.0.1",
    port: Annotated[int, typer.Option(help="port (1-65535)")] = 8765,
    session_dir: Annotated[Path | None, typer.Option(help="where the editing sessions live (default: beside the "
                                                           "video, or SESSION/edit)")] = None,
    person: Annotated[int | None, typer.Option(help="person id to edit first (default: the one edited last, else "
                                                     "the one seen most); switch in the page")] = None,
    videos: Annotated[Path | None, typer.Option(help="a reconstruction's session folder, when not where it was")]
    = None,
    read_only: Annotated[bool, typer.Option("--read-only", help="look without editing (when another editor holds "
                                                                "the session)")] = False,
    open_browser: Annotated[bool, typer.Option("--open", help="open a browser tab")] = False,
) -> None:
    """The browser editor: correct the 3D poses over the video frames; every edit is saved as it is made."""
    import ipaddress
    import secrets

    from ..app.server import check_port_free, serve
    from ..app.sessions import EditLock, open_editing_session, resolve_input

    if not 1 <= port <= 65535:
        raise PolyposeError(f"--port {port} is not a port", fix="give one from 1 to 65535 (default 8765)")
    check_port_free(host, port)
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    token = None if loopback else secrets.token_urlsafe(18)
    url = f"http://{host}:{port}/" + (f"?token={token}" if token else "")
    target = resolve_input(input_path, session_dir)
    lock = None
    if not read_only:  # before the long steps: a second editor stops here, naming the first
        lock = EditLock(target.folder)
        lock.acquire(url.split("?")[0])
    try:
        ws = open_editing_session(input_path, session_dir, person, videos, read_only,
                                  progress=lambda m: console.print(m))
    except BaseException:
        if lock is not None:
            lock.release()
            lock.remove_if_alone()  # a rejected input leaves no editing folder behind
        raise
    console.print(f"{ws.description}\nediting folder: {ws.folder} (person {ws.current}"
                  + (", read-only" if read_only else "") + f")\neditor: {url}")
    if token:
        console.print("[bold]this editor is reachable from other machines: share the URL above (with its token) "
                      "only with people who may edit[/bold]")
    serve(ws, host, port, token, open_browser, lock)
