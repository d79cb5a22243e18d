"""Open a Rerun recording stream for ``--viewer spawn | connect URL | save FILE.rrd | none``.

A viewer is never critical: :func:`open_viewer` catches every failure (no display, nobody
listening at the URL, an unwritable file), reports it, and hands back a *disabled*
:class:`Viewer` whose listener does nothing, so recording, processing and training go on.
Nothing listens on anything but 127.0.0.1: a spawned viewer is started with
``--bind 127.0.0.1`` (the viewer's own default is 0.0.0.0), and this module never serves.

A live viewer (``spawn``, ``connect``) follows the newest data: since rerun-sdk 0.45 the
play state is no longer part of the blueprint, so :func:`open_viewer` asks the viewer
itself (``rerun.Viewer.set_time(play_state="following")``, the viewer-control API) once the
recording shows up there, in a background thread. A server that takes no viewer commands
(``rerun --serve-grpc``, ``rerun --save``) only leaves a note in :attr:`Viewer.notes`.

Playback of a recording (``crankpress view``) ends with :meth:`Viewer.open_on_first_cycle`:
the blueprint again, with trace panels that hold the first complete cycle where a viewer
opens the recording (the start of the timeline: a blueprint of rerun-sdk 0.46 cannot place
the time cursor), and, in a live viewer, the time cursor on that cycle, paused.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import rerun as rr

from . import paths as P

if TYPE_CHECKING:
    import rerun.blueprint as rrb

    from ..recording.output import AtomicOutput
    from .log_blocks import CrankSpan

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
#: How long a live viewer is given to show a new recording before crankpress stops asking it to follow, s.
FOLLOW_WAIT_S = 15.0


@dataclass(frozen=True)
class ViewerSpec:
    """What ``--viewer`` asked for.

    Attributes
    ----------
    mode : str
        One of :data:`VIEWER_MODES`.
    target : str or None
        The URL for ``connect`` (default :data:`DEFAULT_URL`), the .rrd path for ``save``.
    overwrite : bool
        ``save`` may replace an existing file (the command's ``--overwrite``).
    """

    mode: str = "none"
    target: str | None = None
    overwrite: bool = False

    @classmethod
    def parse(cls, words: str | Sequence[str] | None) -> ViewerSpec:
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
    notes : list of str
        What did not work but changes nothing logged (e.g. a server that does not take
        the "follow the newest data" request).
    """

    def __init__(self, rec: rr.RecordingStream | None, spec: ViewerSpec, errors: Iterable[str] | None = None,
                 warn: Callable[[str], object] | None = None) -> None:
        self.rec = rec
        self.spec = spec
        self.errors = list(errors or [])
        self.notes: list[str] = []
        self._warn = warn if warn is not None else _stderr
        self._loggers: list[Callable] = []
        self._follower: threading.Thread | None = None
        self._output: AtomicOutput | None = None  # the AtomicOutput of a ``save``: the .rrd appears on a clean close
        self._live: tuple[str, str] | None = None  # (url, recording id) of a live viewer that takes commands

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

    def call(self, fn: Callable[..., object], *args: Any, **kwargs: Any) -> None:
        """Run ``fn(rec, *args, **kwargs)`` if enabled; a failure disables the viewer."""
        if self.rec is None:
            return
        try:
            fn(self.rec, *args, **kwargs)
        except Exception as exc:  # a viewer never stops the data path
            self.fail(getattr(fn, "__name__", repr(fn)), exc)

    def listener(self, make_logger: Callable[[rr.RecordingStream], Callable[[Any], object]]) -> Callable[[Any], None]:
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

        def listen(block: Any) -> None:
            if logger is None or self.rec is None:
                return
            try:
                logger(block)
            except Exception as exc:  # a viewer never stops the data path
                self.fail(f"logging a {type(block).__name__}", exc)

        listen.logger = logger  # type: ignore[attr-defined]  # the wrapped listener, for close()
        return listen

    def open_on_first_cycle(self, span: CrankSpan | None, *, timeline: str = P.CRANK_ANGLE,
                            **blueprint_options: Any) -> None:
        """End a playback: the viewer opens on the first complete cycle of what was logged.

        Sends :func:`~crankpress.viz.blueprint.build_blueprint` ``(**blueprint_options)`` again
        (it replaces the first one, also in a .rrd file) with the trace panels reaching
        :func:`~crankpress.viz.blueprint.playback_lead_deg` ahead of the cursor, so that the
        cycle is in view where a viewer opens the recording, and asks a live viewer to put its
        time cursor on the cycle's start, paused (a viewer that does not take the request only
        leaves a note). ``span`` is a :class:`~crankpress.viz.log_blocks.BlockLogger`'s; with
        nothing logged on the crank angle (``None``) the blueprint has the live windows.
        """
        from .blueprint import build_blueprint, playback_lead_deg

        if self.rec is None:
            return
        if span is None or span.start_deg is None:
            self.call(lambda rec: rec.send_blueprint(build_blueprint(timeline=timeline, **blueprint_options),
                                                     make_active=True, make_default=True))
            return
        lead = playback_lead_deg(span.start_deg, span.first_cycle_deg)
        blueprint = build_blueprint(lead_deg=lead, timeline=timeline, **blueprint_options)
        self.call(lambda rec: rec.send_blueprint(blueprint, make_active=True, make_default=True))
        if self._live is None or self.rec is None:
            return
        follower, self._follower = self._follower, None
        self.call(lambda rec: rec.flush(timeout_sec=10.0))
        if follower is not None:  # it would set "following" after the cursor is placed
            follower.join(timeout=FOLLOW_WAIT_S)
        at = span.first_cycle_deg if span.first_cycle_deg is not None else span.start_deg
        note = seek_live(*self._live, timeline, at)
        if note is not None:
            self.notes.append(note)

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
        output, self._output = self._output, None
        n_errors = len(self.errors)
        try:
            if rec is not None:
                self._close_stream(rec, timeout_s)
            if output is not None:
                if rec is not None and len(self.errors) == n_errors:
                    output.commit()
                else:  # a failed save leaves no .rrd that looks complete
                    output.abort()
                    self._warn(f"warning: viewer: {output.path} not written (the save failed)")
        except Exception as exc:
            if output is None:  # _close_stream catches its own: only the save's commit/abort get here
                raise
            self.errors.append(f"saving {output.path}: {exc}")
            self._warn(f"warning: viewer: {output.path} not written: {exc}")
            output.abort()
        finally:
            follower, self._follower = self._follower, None
            if follower is not None:  # normally long done: it only waits for the recording to show up
                follower.join(timeout=min(timeout_s, 2.0))

    def abort(self, timeout_s: float = 2.0) -> None:
        """End without keeping anything (the job failed): the stream disconnected, a ``save``'s
        file removed, never committed; never raises."""
        self._loggers = []
        rec, self.rec = self.rec, None
        output, self._output = self._output, None
        try:
            if rec is not None:
                self._close_stream(rec, timeout_s)
        finally:
            if output is not None:
                try:
                    output.abort()
                except OSError as exc:  # pragma: no cover - defensive
                    self.errors.append(f"removing {output.path}: {exc}")
            follower, self._follower = self._follower, None
            if follower is not None:
                follower.join(timeout=min(timeout_s, 2.0))

    def _close_stream(self, rec: rr.RecordingStream, timeout_s: float) -> None:
        try:
            rec.flush(timeout_sec=timeout_s)
        except Exception as exc:
            self.errors.append(f"flush: {exc}")
            self._warn(f"warning: viewer: {exc}")
        try:
            rec.disconnect()
        except Exception as exc:  # pragma: no cover - defensive
            self.errors.append(f"disconnect: {exc}")

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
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
    _terminate(proc)
    raise RuntimeError(f"the viewer did not listen on {BIND_ADDRESS}:{port} within {wait_s:g} s")


def follow_live(url: str, recording_id: str, timeline: str | None = None, *,
                wait_s: float = FOLLOW_WAIT_S) -> str | None:
    """Ask the viewer at ``url`` to follow the newest data of recording ``recording_id``.

    Waits (at most ``wait_s``) until the viewer has the recording, then sets its play state
    to "following" on ``timeline`` (``None``: the viewer's active timeline). This is the
    rerun-sdk >= 0.45 replacement of ``rrb.TimePanel(play_state="following")``.

    Returns
    -------
    str or None
        ``None`` when the viewer follows; otherwise why not (never raises).
    """
    try:
        client = rr.Viewer.connect(url)
        store = _live_store(client, recording_id, wait_s)
        if store is None:
            return f"the viewer at {url} did not show recording {recording_id} within {wait_s:g} s"
        client.set_time(timeline, play_state="following", recording=store)
    except Exception as exc:  # a proxy or an older viewer: nothing logged is affected
        return f"the viewer at {url} did not take the request to follow the newest data ({_first_line(exc)})"
    return None


def _live_store(client: rr.Viewer, recording_id: str, wait_s: float) -> Any:
    """The store id of recording ``recording_id`` once the viewer shows it (None after ``wait_s``)."""
    deadline = time.monotonic() + wait_s
    while True:
        store = next((r.store_id for r in client.get_state().recordings
                      if r.store_id.startswith("Recording:") and r.store_id.endswith(f":{recording_id}")), None)
        if store is not None or time.monotonic() > deadline:
            return store
        time.sleep(0.2)


def seek_live(url: str, recording_id: str, timeline: str, sequence: int, *,
              wait_s: float = FOLLOW_WAIT_S) -> str | None:
    """Put the time cursor of the viewer at ``url`` on ``sequence`` of ``timeline``, paused.

    Returns ``None`` when done, otherwise why not (never raises).
    """
    try:
        client = rr.Viewer.connect(url)
        store = _live_store(client, recording_id, wait_s)
        if store is None:
            return f"the viewer at {url} did not show recording {recording_id} within {wait_s:g} s"
        client.set_time(timeline, sequence=int(sequence), play_state="paused", recording=store)
    except Exception as exc:  # a proxy or an older viewer: nothing logged is affected
        return f"the viewer at {url} did not take the request to show {timeline} {sequence} ({_first_line(exc)})"
    return None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _start_follower(viewer: Viewer, url: str, recording_id: str, timeline: str | None) -> None:
    def run() -> None:
        note = follow_live(url, recording_id, timeline)
        if note is not None:
            viewer.notes.append(note)

    viewer._follower = threading.Thread(target=run, name="crankpress-viewer-follow", daemon=True)
    viewer._follower.start()


def _terminate(proc: subprocess.Popen) -> None:
    """Stop a viewer started by :func:`spawn_viewer`: the ``rerun`` on PATH is a Python shim that
    runs the real binary as its child, so the whole (new) session's process group is signalled."""
    try:
        if hasattr(os, "killpg"):
            os.killpg(proc.pid, signal.SIGTERM)  # start_new_session: the group id is the shim's pid
        else:  # pragma: no cover - Windows
            proc.terminate()
    except OSError:
        pass


def _connect_target(url: str) -> tuple[str, int]:
    parsed = urlparse(url)
    default = 443 if parsed.scheme == "rerun+https" else DEFAULT_PORT
    return parsed.hostname or BIND_ADDRESS, parsed.port or default


def open_viewer(spec: ViewerSpec, *, application_id: str = APPLICATION_ID, recording_name: str | None = None,
                blueprint: rrb.Blueprint | None = None, follow: bool = True,
                warn: Callable[[str], object] | None = None) -> Viewer:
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
    follow : bool
        For ``spawn`` / ``connect``: ask the viewer to follow the newest data (on the
        blueprint's timeline), see :func:`follow_live`. A failure is only a note.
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
    recording_id = str(uuid.uuid4())
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    url = None
    try:
        if spec.mode == "save":
            from ..recording.output import AtomicOutput, OutputKind

            if spec.target is None:
                raise ValueError("--viewer save needs a file name, e.g. --viewer save run.rrd")
            output = AtomicOutput(spec.target, overwrite=spec.overwrite, what=OutputKind.RERUN)
            if not output.path.parent.is_dir():  # a viewer never makes folders
                raise FileNotFoundError(f"folder {output.path.parent} does not exist")
            rec.save(str(output.begin()))
            viewer._output = output
        elif spec.mode == "connect":
            host, port = _connect_target(spec.target or DEFAULT_URL)
            if not port_open(host, port):
                raise RuntimeError(f"no viewer is listening at {spec.target} (start one with `rerun`)")
            url = spec.target
            rec.connect_grpc(url)
        elif spec.mode == "spawn":
            spawn_viewer(DEFAULT_PORT)
            url = f"rerun+http://{BIND_ADDRESS}:{DEFAULT_PORT}/proxy"
            rec.connect_grpc(url)
        if recording_name:
            rec.send_recording_name(recording_name)
        if blueprint is not None:
            rec.send_blueprint(blueprint, make_active=True, make_default=True)
    except Exception as exc:
        viewer.fail(f"{spec.mode} {spec.target or ''}".strip(), exc)
        if viewer._output is not None:
            viewer._output.abort()
            viewer._output = None
        return viewer
    viewer.rec = rec
    if url is not None:
        viewer._live = (url, recording_id)
    if follow and url is not None:
        _start_follower(viewer, url, recording_id, _blueprint_timeline(blueprint))
    return viewer


def _blueprint_timeline(blueprint: rrb.Blueprint | None) -> str | None:
    """The timeline a blueprint's time panel selects, if it says (``rrb.TimePanel(timeline=...)``)."""
    timeline = getattr(getattr(blueprint, "time_panel", None), "timeline", None)
    return timeline if isinstance(timeline, str) else None
