"""A console served behind its token (console.serve) for the access tests, and waiting helpers."""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from console.serve import RunningConsole

TEST_TOKEN = "test-token-" + "x" * 21
"""The served test consoles' session token (32 characters)."""


@contextmanager
def served_console(record: Path, **options: object) -> Iterator[RunningConsole]:
    """The crafted scene's session, served on 127.0.0.1 (a free port) with token TEST_TOKEN and a
    quick deadman (pings every 0.5 s); recording to ``record``. Closed afterwards."""
    from console.serve import start_console
    from console.session import Session, SessionConfig
    from tests.support.cells import crafted_world

    session = Session(SessionConfig(record_path=record), cell=crafted_world())
    settings: dict[str, object] = {"ping_interval_s": 0.5, "ping_timeout_s": 1.0} | options
    console = start_console(session, host="127.0.0.1", port=0, token=TEST_TOKEN, **settings)  # type: ignore[arg-type]
    try:
        yield console
    finally:
        console.close()
        session.close()


def wait_until(condition: Callable[[], bool], timeout_s: float = 30.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def recorded_events(console: RunningConsole, settle_s: float = 0.0) -> list[str]:
    """The session's recorded events so far (the access journal written out first)."""
    from recordings import read_recording

    if settle_s:
        time.sleep(settle_s)
    console.gate.journal.sync()
    recorder = console.session.recorder
    assert recorder is not None
    recorder.flush()
    return read_recording(recorder.path, allow_incomplete=True).events


OPENSSL = shutil.which("openssl")
"""The openssl command line, which makes the tests' self-signed certificates (None: not installed)."""


def self_signed_certificate(directory: Path, name: str = "console", host: str = "127.0.0.1") -> tuple[Path, Path]:
    """A fresh self-signed certificate for ``host`` (and localhost) and its unencrypted key, written
    to ``directory`` as NAME.crt / NAME.key (PEM); valid for a day."""
    assert OPENSSL is not None, "needs the openssl command line"
    cert, key = directory / f"{name}.crt", directory / f"{name}.key"
    subprocess.run(
        [OPENSSL, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(cert), "-days", "1", "-subj", f"/CN={host}",
         "-addext", f"subjectAltName=IP:{host},DNS:localhost"],
        check=True, capture_output=True, timeout=30,
    )
    return cert, key
