"""Crash safety for session recordings: what a cut-short ``.rrd`` still holds, and how to get it back.

A console killed with ``kill -9`` (a crash, a power cut) leaves its recording without the footer that
``SessionRecorder.close()`` writes, and possibly with its last message half written. Rerun's reader
rejects a half-written last message outright, and ``rerun rrd verify`` rejects a file without a
footer. Everything before that point is intact, though: the recorder flushes each operator step
(and syncs each finished episode) to the file as it goes.

- :func:`scan_recording` walks the file's message framing (12-byte stream header ``RRF2...``, then
  messages of ``kind: u64, length: u64, payload``, an ``End`` message of kind 0 before the footer)
  and says where the last complete message ends.
- :func:`complete_prefix_copy` writes that prefix to a temporary file the reader can load
  (:func:`recordings.read_recording` with ``allow_incomplete=True`` uses it).
- :func:`recover_recording` turns a cut-short file into a new, complete one next to it
  (``FILE.recovered.rrd``, with ``rerun rrd merge --continue-on-error`` on the intact prefix: same
  application id, recording id, blueprint and rows) and checks the result with ``rerun rrd verify``.
  The original file is never modified.
- :func:`check_record_path` says, before a session starts, whether a recording can be written at a
  path at all (a missing or unwritable directory, a full disk), as a sentence.

Nothing here imports rerun's Python SDK; the rerun CLI runs as a subprocess.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

STREAM_MAGIC = b"RRF2"
STREAM_HEADER_BYTES = 12
MESSAGE_HEADER_BYTES = 16
END_KIND = 0
MAX_KIND = 64
"""Message kinds are small integers; anything larger is not a message header (a torn write)."""
MIN_FREE_BYTES = 64 * 1024 * 1024
"""A record path with less free space than this is refused at start (a session writes MBs a minute)."""
RECOVERED_SUFFIX = ".recovered.rrd"


class RecoveryError(ValueError):
    """A recording could not be recovered; the message says why."""


@dataclass(frozen=True)
class RecordingScan:
    """Where a recording file's intact messages end.

    size: the file's size in bytes. intact_bytes: the length of the prefix made of whole messages
    (the stream header included). messages: how many whole messages that prefix holds. ended: an
    ``End`` message was found (the recorder was closed; a footer follows it). torn_bytes: bytes after
    the intact prefix that do not form a whole message (a write cut short), 0 for a clean file.
    """

    path: Path
    size: int
    intact_bytes: int
    messages: int
    ended: bool

    @property
    def torn_bytes(self) -> int:
        return 0 if self.ended else self.size - self.intact_bytes

    @property
    def complete(self) -> bool:
        """Closed properly: the file has its End message (and the footer after it)."""
        return self.ended

    def describe(self) -> str:
        if self.ended:
            return f"{self.path} is complete ({self.messages} messages, {self.size} bytes)"
        torn = f"; the last {self.torn_bytes} bytes are a message cut short" if self.torn_bytes else ""
        return (
            f"{self.path} is incomplete: it was not closed (no footer; the console was stopped abruptly?); "
            f"{self.messages} whole messages ({self.intact_bytes} of {self.size} bytes) are readable{torn}"
        )


def scan_recording(path: str | Path) -> RecordingScan:
    """Walk the message framing of an ``.rrd`` file (see the module docstring). Raises RecoveryError
    when the file is not a Rerun recording at all."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as handle:
            header = handle.read(STREAM_HEADER_BYTES)
            if len(header) < STREAM_HEADER_BYTES or not header.startswith(STREAM_MAGIC):
                raise RecoveryError(f"{path} is not a Rerun recording (.rrd): it does not start with {STREAM_MAGIC!r}")
            offset = STREAM_HEADER_BYTES
            messages = 0
            while offset + MESSAGE_HEADER_BYTES <= size:
                handle.seek(offset)
                kind, length = struct.unpack("<QQ", handle.read(MESSAGE_HEADER_BYTES))
                end = offset + MESSAGE_HEADER_BYTES + length
                if kind > MAX_KIND or end > size:
                    break  # a torn write: the header or its payload did not all reach the disk
                offset = end
                messages += 1
                if kind == END_KIND:
                    return RecordingScan(path, size, offset, messages, ended=True)
    except OSError as exc:
        raise RecoveryError(f"cannot read {path}: {exc.strerror or exc}") from exc
    return RecordingScan(path, size, offset, messages, ended=False)


@contextmanager
def complete_prefix_copy(scan: RecordingScan) -> Iterator[Path]:
    """A temporary file holding the intact prefix of a cut-short recording (removed afterwards)."""
    if scan.intact_bytes <= STREAM_HEADER_BYTES:
        raise RecoveryError(f"{scan.path} holds no complete message: nothing was recorded before it was cut short")
    with tempfile.TemporaryDirectory(prefix="pick-console-recover-") as tmp:
        prefix = Path(tmp) / scan.path.name
        with scan.path.open("rb") as source, prefix.open("wb") as target:
            left = scan.intact_bytes
            while left > 0:
                block = source.read(min(left, 1 << 20))
                if not block:
                    break
                target.write(block)
                left -= len(block)
        yield prefix


def recovered_path_for(path: str | Path) -> Path:
    """Where :func:`recover_recording` writes by default: ``FILE.recovered.rrd`` beside ``FILE``."""
    path = Path(path)
    stem = path.name[: -len(".rrd")] if path.name.endswith(".rrd") else path.name
    return path.with_name(stem + RECOVERED_SUFFIX)


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_recording` did. output: the complete file (the input itself when it was
    already complete). scan: the input's framing. recovered: a new file was written."""

    source: Path
    output: Path
    scan: RecordingScan
    recovered: bool

    def describe(self) -> str:
        if not self.recovered:
            return f"{self.source} is already complete; nothing to recover."
        return (
            f"Recovered {self.scan.messages} messages of {self.source} into {self.output} "
            f"(passes rerun rrd verify); the original is unchanged."
        )


def rerun_cli_path() -> Path:
    """The real ``rerun`` binary (not the Python wrapper in the venv's bin, which spawns it)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file():
            return binary
    for candidate in (Path(sys.executable).parent / "rerun", shutil.which("rerun")):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    raise RecoveryError("the 'rerun' command-line tool was not found (it ships with rerun-sdk)")


def rrd_verify(path: str | Path, *, timeout_s: float = 120.0) -> None:
    """Run ``rerun rrd verify`` on a file; raise RecoveryError with its complaint on failure."""
    path = Path(path)
    command = [str(rerun_cli_path()), "rrd", "verify", str(path)]
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise RecoveryError(f"rerun rrd verify took longer than {timeout_s:.0f} s on {path}") from exc
    except OSError as exc:
        raise RecoveryError(f"could not run {command[0]}: {exc}") from exc
    if proc.returncode != 0:
        lines = [line for line in (proc.stderr + "\n" + proc.stdout).splitlines() if line.strip()]
        detail = " | ".join(line.strip() for line in lines if "Welcome" not in line)[-600:]
        raise RecoveryError(f"rerun rrd verify failed on {path} (exit {proc.returncode}): {detail}")


def recover_recording(
    path: str | Path, output: str | Path | None = None, *, overwrite: bool = False, timeout_s: float = 300.0
) -> RecoveryReport:
    """Write a complete copy of a cut-short recording (see the module docstring) and verify it.

    output: default ``FILE.recovered.rrd``. An existing output is replaced only with ``overwrite``.
    A recording that is already complete is left alone (``recovered`` False, output = the input).
    """
    source = Path(path)
    if not source.is_file():
        raise RecoveryError(f"recording not found: {source}")
    scan = scan_recording(source)
    if scan.complete:
        return RecoveryReport(source, source, scan, recovered=False)
    target = Path(output) if output is not None else recovered_path_for(source)
    if target.resolve() == source.resolve():
        raise RecoveryError("the recovered file must not replace the original: choose another output path")
    if target.exists() and not overwrite:
        raise RecoveryError(f"{target} already exists (pass --force to replace it)")
    problem = check_record_path(target, min_free_bytes=scan.intact_bytes + (1 << 20))
    if problem is not None:
        raise RecoveryError(problem)
    partial = target.with_name(target.name + ".partial")
    with complete_prefix_copy(scan) as prefix:
        command = [str(rerun_cli_path()), "rrd", "merge", "--continue-on-error", str(prefix), "-o", str(partial)]
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL
            )
        except subprocess.TimeoutExpired as exc:
            partial.unlink(missing_ok=True)
            raise RecoveryError(f"rerun rrd merge took longer than {timeout_s:.0f} s on {source}") from exc
        except OSError as exc:
            raise RecoveryError(f"could not run {command[0]}: {exc}") from exc
    if done.returncode != 0 or not partial.is_file():
        partial.unlink(missing_ok=True)
        detail = " | ".join(line.strip() for line in done.stderr.splitlines() if "ERROR" in line or "rror" in line)
        raise RecoveryError(f"rerun rrd merge could not rewrite {source} (exit {done.returncode}): {detail[-400:]}")
    try:
        rrd_verify(partial, timeout_s=timeout_s)
    except RecoveryError as exc:
        partial.unlink(missing_ok=True)
        raise RecoveryError(f"the recovered copy of {source} does not verify: {exc}") from exc
    os.replace(partial, target)
    return RecoveryReport(source, target, scan, recovered=True)


def default_record_path(now: datetime | None = None) -> Path:
    """Where a session records when not told: ``runs/session-<local time>.rrd``."""
    return Path("runs") / f"session-{(now or datetime.now()).strftime('%Y%m%d-%H%M%S')}.rrd"


def check_record_path(path: str | Path, *, min_free_bytes: int = MIN_FREE_BYTES) -> str | None:
    """None when a recording can be written at ``path``; otherwise why not, as a sentence.

    Checks: the path is not a directory; its directory exists or can be created; a file can be
    created and written there (tried, then removed unless it existed); the disk has at least
    ``min_free_bytes`` free.
    """
    path = Path(path)
    if path.is_dir():
        return f"{path} is a directory, not a file"
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the directory {parent}: {exc.strerror or exc}"
    existed = path.exists()
    if existed and not path.is_file():
        return f"{path} is not a regular file"
    if existed:
        if not os.access(path, os.W_OK):
            return f"cannot write {path}: permission denied"
    else:
        try:
            with path.open("wb") as handle:
                handle.write(b"\0")
                handle.flush()
                os.fsync(handle.fileno())
        except OSError as exc:
            return f"cannot write {path}: {exc.strerror or exc}"
        finally:
            with suppress(OSError):
                path.unlink()
    try:
        free = shutil.disk_usage(parent).free
    except OSError as exc:
        return f"cannot tell how much space is left on {parent}: {exc.strerror or exc}"
    if free < min_free_bytes:
        return f"the disk holding {parent} is full or nearly so ({free / 1e6:.1f} MB free, {min_free_bytes / 1e6:.0f} MB needed)"
    return None
