"""Open a Rerun recording stream for ``--viewer spawn | connect URL | save FILE.rrd | none``.

A viewer is never critical: :func:`open_viewer` catches every failure (no display, nobody
listening at the URL, an unwritable file), reports it, and hands back a *disabled*
:class:`Viewer` whose listener does nothing, so recording, processing and training go on.
Nothing listens on anything but 127.0.0.1: a spawned viewer is started with
``--bind 127.0.0.1`` (the viewer's own default is 0.0.0.0), and this module never serves.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import rerun as rr

#: Values of ``--viewer``.
VIEWER_MODES = ("none", "spawn", "connect", "save")
#: Port of a spawned viewer, and of ``connect`` without a URL.
DEFAULT_PORT = 9876
#: Where ``--viewer connect`` goes without a URL: a viewer on this machine.
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
#: Loopback only, unless a URL says otherwise.
BIND_ADDRESS = "127.0.0.1"
APPLICATION_ID = "crankpress"
_URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")


@dataclass(frozen=True)
class ViewerSpec:
    """What ``--viewer`` asked for.

    Attributes
    ----------
    mode : str
        One of :data:`VIEWER_MODES`.
    target : str or None
        The URL for ``connect`` (default :data:`DEFAULT_URL`), the .rrd path for ``save``.
    """

    mode: str = "none"
    target: str | None = None

    @classmethod
    def parse(cls, words) -> "ViewerSpec":
        """``["save", "run.rrd"]`` / ``["connect"]`` / ``"none"`` -> a spec (ValueError if invalid)."""
        words = [words] if isinstance(words, str) else list(words or ["none"])
        mode, rest = words[0], words[1:]
        if mode not in VIEWER_MODES:
            raise ValueError(f"--viewer must be one of {', '.join(VIEWER_MODES)}, got {mode!r}")
        if len(rest) > 1 or (mode in ("none", "spawn") and rest):
            raise ValueError(f"--viewer {mode} takes {'one argument' if mode == 'save' else 'no argument'}"
                             f", got {' '.join(words)!r}")
        if mode == "save" and not rest:
            raise ValueError("--viewer save needs a file name, e.g. --viewer save run.rrd")
        if mode == "connect":
            url = rest[0] if rest else DEFAULT_URL
            if urlparse(url).scheme not in _URL_SCHEMES:
                raise ValueError(f"--viewer connect URL must start with rerun+http:// (or rerun://, "
                                 f"rerun+https://), got {url!r}; e.g. {DEFAULT_URL}")
            return cls(mode, url)
        return cls(mode, rest[0] if rest else None)


class Viewer:
    """A recording stream that may be disabled; failures are kept, never raised.

    Attributes
    ----------
    rec : rerun.RecordingStream or None
        The stream to log to; ``None`` when the viewer is off or failed.
    spec : ViewerSpec
    errors : list of str
        What went wrong, in order (opening, logging, closing).
    """

    def __init__(self, rec, spec: ViewerSpec, errors=None, warn=None):
        self.rec = rec
        self.spec = spec
        self.errors = list(errors or [])
        self._warn = warn if warn is not None else _stderr
        self._loggers = []

    @property
    def enabled(self) -> bool:
        """True while there is a stream to log to."""
        return self.rec is not None

    def fail(self, what: str, exc: BaseException) -> None:
        """Record a failure, tell the user once, and stop logging."""
        message = f"viewer disabled: {what}: {exc}"
        self.errors.append(message)
        self._warn(f"warning: {message} (the data path is not affected)")
        self.rec = None

    def call(self, fn, *args, **kwargs) -> None:
        """Run ``fn(rec, *args, **kwargs)`` if enabled; a failure disables the viewer."""
        if self.rec is None:
            return
        try:
            fn(self.rec, *args, **kwargs)
        except Exception as exc:  # a viewer never stops the data path
            self.fail(getattr(fn, "__name__", repr(fn)), exc)

    def listener(self, make_logger):
        """A block listener ``f(block)`` for the recorder or pipeline.

        ``make_logger(rec)`` builds the real listener (e.g.
        :class:`~crankpress.viz.log_blocks.BlockLogger`); the returned callable catches
        its exceptions and becomes a no-op after the first one.
        """
        logger = None
        if self.rec is not None:
            try:
                logger = make_logger(self.rec)
                self._loggers.append(logger)
            except Exception as exc:
                self.fail("listener", exc)

        def listen(block) -> None:
            if logger is None or self.rec is None:
                return
            try:
                logger(block)
            except Exception as exc:  # a viewer never stops the data path
                self.fail(f"logging a {type(block).__name__}", exc)

        listen.logger = logger
        return listen

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush and disconnect (waits at most about ``timeout_s``); never raises."""
        for logger in self._loggers:
            if self.rec is not None and hasattr(logger, "flush"):
                try:
                    logger.flush()
                except Exception as exc:
                    self.fail("flushing the last values", exc)
        self._loggers = []
        rec, self.rec = self.rec, None
        if rec is None:
            return
        try:
            rec.flush(timeout_sec=timeout_s)
        except Exception as exc:
            self.errors.append(f"flush: {exc}")
            self._warn(f"warning: viewer: {exc}")
        try:
            rec.disconnect()
        except Exception as exc:  # pragma: no cover - defensive
            self.errors.append(f"disconnect: {exc}")

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def port_open(host: str, port: int, timeout_s: float = 0.5) -> bool:
    """Whether something accepts TCP connections at ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def rerun_executable() -> str | None:
    """The ``rerun`` viewer binary next to this Python, else on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    return shutil.which("rerun")


def has_display() -> bool:
    """Whether a native window can be opened (always assumed off Linux)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def spawn_viewer(port: int = DEFAULT_PORT, wait_s: float = 10.0) -> subprocess.Popen | None:
    """Start a native viewer listening on 127.0.0.1:``port`` (reuse one already there).

    Returns the process (``None`` when a viewer was already listening). Raises
    RuntimeError when there is no display, no ``rerun`` binary, or it does not come up.
    """
    if port_open(BIND_ADDRESS, port):
        return None
    if not has_display():
        raise RuntimeError("no display (DISPLAY / WAYLAND_DISPLAY unset); use --viewer save FILE.rrd "
                           "and open the file later with `rerun FILE.rrd`")
    exe = rerun_executable()
    if exe is None:
        raise RuntimeError("the `rerun` viewer binary was not found")
    cmd = [exe, "--bind", BIND_ADDRESS, "--port", str(port), "--memory-limit", "75%", "--hide-welcome-screen"]
    env = dict(os.environ, RERUN_APP_ONLY="true")
    proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the viewer exited at start (status {proc.returncode}): {' '.join(cmd)}")
        if port_open(BIND_ADDRESS, port, timeout_s=0.2):
            return proc
        time.sleep(0.1)
    proc.terminate()
    raise RuntimeError(f"the viewer did not listen on {BIND_ADDRESS}:{port} within {wait_s:g} s")


def _connect_target(url: str) -> tuple[str, int]:
    parsed = urlparse(url)
    default = 443 if parsed.scheme == "rerun+https" else DEFAULT_PORT
    return parsed.hostname or BIND_ADDRESS, parsed.port or default


def open_viewer(spec: ViewerSpec, *, application_id: str = APPLICATION_ID, recording_name: str | None = None,
                blueprint=None, warn=None) -> Viewer:
    """Open the stream ``spec`` asks for; a failure gives a disabled :class:`Viewer`.

    Parameters
    ----------
    spec : ViewerSpec
    application_id : str
        Rerun application id (one blueprint per application in the viewer).
    recording_name : str, optional
        Shown in the viewer's recording list (e.g. the .mcap file name).
    blueprint : rerun.blueprint.Blueprint, optional
        Sent as the active and default blueprint.
    warn : callable, optional
        ``warn(message)`` for failures; default prints to stderr.

    Returns
    -------
    Viewer
        ``viewer.rec`` is ``None`` for ``none`` and after a failure (see ``viewer.errors``).
    """
    viewer = Viewer(None, spec, warn=warn)
    if spec.mode == "none":
        return viewer
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    try:
        if spec.mode == "save":
            rec.save(spec.target)
        elif spec.mode == "connect":
            host, port = _connect_target(spec.target)
            if not port_open(host, port):
                raise RuntimeError(f"no viewer is listening at {spec.target} (start one with `rerun`)")
            rec.connect_grpc(spec.target)
        elif spec.mode == "spawn":
            spawn_viewer(DEFAULT_PORT)
            rec.connect_grpc(f"rerun+http://{BIND_ADDRESS}:{DEFAULT_PORT}/proxy")
        if recording_name:
            rec.send_recording_name(recording_name)
        if blueprint is not None:
            rec.send_blueprint(blueprint, make_active=True, make_default=True)
    except Exception as exc:
        viewer.fail(f"{spec.mode} {spec.target or ''}".strip(), exc)
        return viewer
    viewer.rec = rec
    return viewer
