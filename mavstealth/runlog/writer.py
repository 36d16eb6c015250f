"""The run log writer: one MCAP file per run that tells the whole story, drawn by Foxglove as is.

:class:`RunLog` writes ``run.mcap`` with the official ``mcap`` library (zstd chunks, JSON
messages with ``jsonschema`` schemas, topics in :mod:`mavstealth.runlog.schemas`). It owns the
file, the schema and channel registration, the background queue of MAVLink frames and the
flushes; what goes into the file is built by :mod:`mavstealth.runlog.messages` (one builder per
topic family) and written here with :meth:`RunLog.write_messages`:

* metadata records: the run (tool, version, command line, seed, start time), the Python and
  dependency versions, the scenario (file verbatim and parsed), and the end of the run;
* the plan: trajectory (``foxglove.GeoJSON`` and ``foxglove.LocationFix``), radars, detection
  maps, one message per planned cell (formation offsets, phase bits, sectors, planned and
  expected suppression, the tolerance it needs), ant colony convergence and the Dijkstra gap;
* the missions: every UAV's item list;
* the sim: per-UAV ``foxglove.LocationFix`` tracks, a ``foxglove.SceneUpdate`` of the swarm
  around its centroid (frame ``swarm``, moved by ``foxglove.FrameTransform``) and of the radars,
  formation error per UAV, separation, violations, planned vs achieved Pd per cell;
* MAVLink: every frame sent or received, raw bytes (base64) and decoded fields, per vehicle, at
  the time it crossed the wire (:meth:`RunLog.frame_sink` hands a thread-safe ``FrameSink`` to
  the links);
* ``/log``: ``foxglove.Log`` lines (progress, warnings, the error that ended a failed run).

Crash safety: a background thread finishes the chunk in progress every ``flush_interval_s``
(``Writer.flush``), so a run killed with SIGKILL loses at most that much; used as a context
manager, the log is finished in ``finally`` (end record, summary, footer) whatever happens.
A file whose summary is missing is still read by :mod:`mavstealth.runlog.review`.

Write failures: the log is streamed into its own name (so a killed run keeps what was flushed),
so it cannot be renamed into place at the end. When the file system refuses a write
(``ulimit -f``: "File too large", a full disk), the log cannot be finished: the truncated file
is removed, and every later call (and :meth:`RunLog.close`, if nothing saw it yet) raises one
:class:`~mavstealth.model.errors.RunLogError` that names the file.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import os
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from mcap.writer import CompressionType, Writer

from mavstealth import __version__
from mavstealth.model.errors import RunLogError
from mavstealth.model.frame_record import FrameRecord, FrameSink
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.foxglove import LogLevel
from mavstealth.runlog.messages import LogMessage, dumps, frame_message, log_line, run_metadata

FRAME_DRAIN_PERIOD_S = 0.2  # how often the background thread writes queued MAVLink frames


class RunStatus(enum.Enum):
    """How a run ended (the ``status`` of the ``mavstealth.end`` metadata record)."""

    OK = "ok"  # finished, every check passed
    FAILED = "failed"  # finished, but a check failed (tolerance, separation, upload)
    ERROR = "error"  # an exception ended the run
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM


class RunLog:
    """Writer of one run's MCAP log.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create (its directory is created).
    chunk_size_bytes : int
        Uncompressed chunk size before a chunk is compressed (zstd) and written.
    flush_interval_s : float or None
        The chunk in progress is written at least this often (bounded loss on SIGKILL);
        ``None`` disables the background flush.
    clock_ns : callable
        Wall clock in ns (``time.time_ns``); tests pass their own.

    Use it as a context manager (``with RunLog(path) as log:``); ``__exit__`` finishes the file
    and records how the run ended. All methods are thread-safe.
    """

    def __init__(self, path: str | Path, *, chunk_size_bytes: int = 1 << 20, flush_interval_s: float | None = 1.0,
                 clock_ns: Callable[[], int] = time.time_ns, compression: CompressionType = CompressionType.ZSTD):
        self.path = Path(path)
        self._clock_ns = clock_ns
        self._lock = threading.RLock()
        self._stream = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._chunk_size = int(chunk_size_bytes)
        self._compression = compression
        self._flush_interval_s = flush_interval_s
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        self._dirty = False
        self._closed = False
        # MAVLink frames queue here and are written by the background thread: a link's hot
        # path never waits for the writer's lock (held while a chunk is compressed).
        self._frames: collections.deque[FrameRecord] = collections.deque()
        self._frame_observers: list[Callable[[FrameRecord], Iterable[LogMessage]]] = []
        self.start_time_ns: int | None = None
        self.message_count = 0
        self.frame_count = 0
        self.dropped_frames = 0
        self.observer_errors = 0
        self.status: RunStatus | None = None
        self.exit_code: int | None = None
        self._failure: RunLogError | None = None  # the file system refused a write
        self._failure_seen = False  # raised to a caller other than the flush thread

    # ---- write failures --------------------------------------------------------------------

    @property
    def failed(self) -> bool:
        """True once a write failed: the log cannot be finished and was removed."""
        return self._failure is not None

    def _raise_failure(self) -> None:
        if self._failure is not None:
            if threading.current_thread() is not self._flusher:
                self._failure_seen = True
            raise self._failure

    @contextlib.contextmanager
    def _writing(self):
        """Around every write to the file: an ``OSError`` becomes the log's one failure, named."""
        self._raise_failure()
        try:
            yield
        except OSError as exc:
            if self._failure is None:
                self._failure = RunLogError(f"{self.path}: cannot write the run log: {exc.strerror or exc}; "
                                            "the incomplete log was removed")
                self._failure.__cause__ = exc
                self._discard()
            self._raise_failure()

    def _discard(self) -> None:
        """Close and remove the file that can no longer be finished."""
        self._closed = True
        if self._stream is not None:
            with contextlib.suppress(OSError):
                self._stream.close()
        with contextlib.suppress(OSError):
            self.path.unlink()

    # ---- life cycle ------------------------------------------------------------------------

    def open(self) -> "RunLog":
        with self._lock:
            if self._writer is not None:
                return self
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = open(self.path, "wb")
            with self._writing():
                self._writer = Writer(self._stream, chunk_size=self._chunk_size, compression=self._compression)
                self._writer.start(profile=rs.RUNLOG_PROFILE, library=f"mavstealth {__version__}")
                self._stream.flush()
            self.start_time_ns = self._clock_ns()
        if self._flush_interval_s:
            self._flusher = threading.Thread(target=self._flush_loop, name="runlog-flush", daemon=True)
            self._flusher.start()
        return self

    def __enter__(self) -> "RunLog":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            status = self.status or RunStatus.OK
            error = ""
        elif issubclass(exc_type, KeyboardInterrupt):
            status, error = RunStatus.INTERRUPTED, "interrupted (KeyboardInterrupt or SIGTERM)"
        else:
            status = RunStatus.ERROR
            error = f"{exc_type.__name__}: {exc}"
            try:
                self.log(LogLevel.FATAL, "".join(traceback.format_exception(exc_type, exc, tb)))
            except Exception:  # the log must still be finished below
                pass
        self.close(status, error=error)
        return False

    def close(self, status: RunStatus | None = None, *, exit_code: int | None = None, error: str = "") -> None:
        """Write the end record, the summary and the footer, and close the file (idempotent)."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            if self._failure is not None:
                self._closed = True
                if not self._failure_seen:  # only the flush thread met it: the caller must hear of it
                    self._raise_failure()
                return
            if not self._closed and self._writer is not None:
                self._drain_frames()
            if self._failure is not None:
                self._raise_failure()
            if self._closed or self._writer is None:
                self._closed = True
                return
            status = status or self.status or RunStatus.OK
            if exit_code is None:
                exit_code = self.exit_code if self.exit_code is not None else (0 if status is RunStatus.OK else 1)
            with self._writing():
                self._finish(status, exit_code, error)

    def _finish(self, status: RunStatus, exit_code: int, error: str) -> None:
        """The end record, the summary and the footer; the file closed (caller holds the lock)."""
        try:
            end_ns = self._clock_ns()
            self._writer.add_metadata(rs.META_END, {
                "status": status.value,
                "exit_code": str(exit_code),
                "error": error,
                "end_time_ns": str(end_ns),
                "duration_s": f"{(end_ns - (self.start_time_ns or end_ns)) / 1e9:.3f}",
                "messages": str(self.message_count),
                "mavlink_frames": str(self.frame_count),
                "dropped_frames": str(self.dropped_frames),
            })
            self._writer.finish()
        finally:
            self._closed = True
            try:
                self._stream.flush()
                os.fsync(self._stream.fileno())
            finally:
                self._stream.close()

    def set_outcome(self, status: RunStatus, exit_code: int) -> None:
        """What ``close`` records when the context ends without an exception."""
        self.status = status
        self.exit_code = exit_code

    def flush(self) -> None:
        """Write the queued frames and the chunk in progress now (the background thread's job)."""
        with self._lock:
            if self._writer is not None and not self._closed:
                self._drain_frames()
            if self._writer is not None and not self._closed and self._dirty:
                with self._writing():
                    self._writer.flush()
                self._dirty = False

    def _flush_loop(self) -> None:
        period_s = min(self._flush_interval_s, FRAME_DRAIN_PERIOD_S)
        waited_s = 0.0
        while not self._stop.wait(period_s):
            waited_s += period_s
            try:
                if waited_s >= self._flush_interval_s:
                    waited_s = 0.0
                    self.flush()
                else:
                    with self._lock:
                        if self._writer is not None and not self._closed:
                            self._drain_frames()
            except Exception:  # a failing disk shows up in the main thread's writes
                return

    def _drain_frames(self) -> None:
        """Write every queued frame and what the frame observers make of it (caller holds the lock)."""
        while self._frames:
            rec = self._frames.popleft()
            try:
                self.log_frame(rec)
            except Exception:
                self.dropped_frames += 1
                continue
            self._observe(rec)

    def _observe(self, rec: FrameRecord) -> None:
        for observe in self._frame_observers:
            try:
                self.write_messages(observe(rec))
            except Exception:  # a decoder's fault must not cost the frames
                with self._lock:
                    self.observer_errors += 1

    def add_frame_observer(self, observe: Callable[[FrameRecord], Iterable[LogMessage]]) -> None:
        """Also write ``observe(frame)``'s messages for every MAVLink frame, as the frames are
        written (the background thread, every 0.2 s; e.g. ``runlog.flown_track.FlownTrackStream.on_frame``)."""
        with self._lock:
            self._frame_observers.append(observe)

    @property
    def closed(self) -> bool:
        return self._closed

    # ---- low level ---------------------------------------------------------------------------

    def now_ns(self) -> int:
        return self._clock_ns()

    def _channel(self, topic: str, schema_name: str | None = None) -> int:
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        schema_name = schema_name or rs.schema_for_topic(topic)
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(schema_name, "jsonschema", rs.schema_bytes(schema_name))
            self._schema_ids[schema_name] = sid
        cid = self._writer.register_channel(topic, "json", sid)
        self._channel_ids[topic] = cid
        return cid

    def write(self, topic: str, message: Any, log_time_ns: int | None = None, *,
              publish_time_ns: int | None = None) -> None:
        """Add one JSON message to ``topic`` (its schema from :func:`runlog_schemas.schema_for_topic`)."""
        data = dumps(message)
        with self._lock:
            self._raise_failure()
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            t = self._clock_ns() if log_time_ns is None else int(log_time_ns)
            with self._writing():
                self._writer.add_message(self._channel(topic), log_time=t, data=data,
                                         publish_time=t if publish_time_ns is None else int(publish_time_ns))
            self.message_count += 1
            self._dirty = True

    def write_json_bytes(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Add a message already encoded as JSON (hot paths that format their own text)."""
        with self._lock:
            self._raise_failure()
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            with self._writing():
                self._writer.add_message(self._channel(topic), log_time=int(log_time_ns), data=data,
                                         publish_time=int(log_time_ns))
            self.message_count += 1
            self._dirty = True

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """An MCAP metadata record; values are stored as strings (JSON for non-strings)."""
        data = {str(k): v if isinstance(v, str) else dumps(v).decode("utf-8") for k, v in values.items()}
        with self._lock:
            self._raise_failure()
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            with self._writing():
                self._writer.add_metadata(name, data)
            self._dirty = True

    def write_messages(self, messages: Iterable[LogMessage]) -> int:
        """Write built messages (:mod:`mavstealth.runlog.messages`) in order; returns how many."""
        n = 0
        for m in messages:
            if isinstance(m.data, bytes):
                self.write_json_bytes(m.topic, m.data, m.log_time_ns)
            else:
                self.write(m.topic, m.data, m.log_time_ns)
            n += 1
        return n

    def log(self, level: LogLevel, message: str, *, time_ns: int | None = None, name: str = "mavstealth") -> None:
        """A ``foxglove.Log`` line on ``/log``."""
        self.write_messages([log_line(level, message, self._clock_ns() if time_ns is None else int(time_ns),
                                      name=name)])

    def write_run_metadata(self, *, command: str, argv: Sequence[str], seed: int | None = None,
                           scenario: Any = None, scenario_path: str | Path | None = None,
                           scenario_text: str | None = None, extra: Mapping[str, Any] | None = None) -> None:
        """The run, versions and scenario metadata records (call once, right after opening);
        ``scenario_path`` is read for the scenario's text unless ``scenario_text`` is given."""
        if scenario is not None and scenario_text is None and scenario_path is not None:
            scenario_text = Path(scenario_path).read_text(encoding="utf-8")
        for record in run_metadata(command=command, argv=argv, start_time_ns=self.start_time_ns or self._clock_ns(),
                                   seed=seed, scenario=scenario, scenario_path=scenario_path,
                                   scenario_text=scenario_text, extra=extra):
            self.add_metadata(record.name, record.values)

    # ---- MAVLink frames ----------------------------------------------------------------------

    def log_frame(self, rec: FrameRecord) -> None:
        """One MAVLink frame on ``/mavlink/<vehicle>`` at its wire time."""
        self.write_messages([frame_message(rec)])
        with self._lock:
            self.frame_count += 1

    def frame_sink(self) -> FrameSink:
        """A thread-safe ``FrameSink``: never raises into the link (a closed log drops and counts)."""

        if not self._flush_interval_s:  # no background thread: write in the caller

            def sink(rec: FrameRecord) -> None:
                try:
                    self.log_frame(rec)
                except Exception:
                    with self._lock:
                        self.dropped_frames += 1
                    return
                self._observe(rec)

            return sink

        def sink(rec: FrameRecord) -> None:
            if self._closed:
                self.dropped_frames += 1
            else:
                self._frames.append(rec)  # deque.append is atomic

        return sink

    def write_queued_frames(self) -> int:
        """Write the MAVLink frames queued so far; returns how many frames the log holds."""
        with self._lock:
            if self._writer is not None and not self._closed:
                self._drain_frames()
            return self.frame_count


__all__ = ["RunLog", "RunStatus"]
