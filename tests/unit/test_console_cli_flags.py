"""Every flag of `pick-console` is checked before anything slow starts: a bad one is a message and
exit status 2, never a traceback. Includes the bind rule (no token, no network) and the replay
viewer's bind address."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from access import bind_problem, is_loopback, token_problem
from console import cli
from console.cli import main
from tests.support.served import OPENSSL, self_signed_certificate

BAD_FLAGS = [
    (["--port", "99999"], "--port must be between 0 and 65535"),
    (["--port", "-1"], "--port must be between 0 and 65535"),
    (["--port", "abc"], "invalid int value"),
    (["--port", "1e3"], "invalid int value"),
    (["--objects", "0"], "--objects must be between 1 and 10"),
    (["--objects", "11"], "--objects must be between 1 and 10"),
    (["--threshold", "nan"], "--threshold must be in [0, 1]"),
    (["--threshold", "inf"], "--threshold must be in [0, 1]"),
    (["--threshold", "-0.1"], "--threshold must be in [0, 1]"),
    (["--threshold", "1e400"], "--threshold must be in [0, 1]"),
    (["--seed", "-3"], "--seed must be non-negative"),
    (["--seed", "99999999999999999999"], "--seed must be at most 2147483647"),
    (["--max-viewers", "0"], "--max-viewers must be between 1 and 256"),
    (["--model", ""], "--model must be a backend name"),
    (["--model", "embed\x00ded"], "--model must be a backend name"),
    (["--token", "short"], "--token must be at least 16 characters"),
    (["--token", "has spaces in it, sixteen+"], "--token may only hold"),
    (["--token", "a" * 20, "--no-token"], "contradict each other"),
    (["--record", "x.rrd", "--no-record"], "contradict each other"),
    (["--host", "not a host"], "is not an IP address or a name"),
    (["--host", "999.1.1.1"], "is not an IP address or a name"),
    (["--host", "0.0.0.0", "--no-token"], "refusing to serve on 0.0.0.0 without a token"),
    (["--host", "::", "--no-token"], "without a token"),
    (["--certfile", "console.crt"], "--certfile needs --keyfile too"),
    (["--keyfile", "console.key"], "--keyfile needs --certfile too"),
    (["--unknown-flag"], "unrecognized arguments"),
]


@pytest.mark.parametrize(("args", "message"), BAD_FLAGS, ids=[" ".join(a)[:40] for a, _ in BAD_FLAGS])
def test_bad_flags_are_a_message_not_a_traceback(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_an_empty_token_in_the_environment_is_refused(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("PICK_CONSOLE_TOKEN", "")
    assert main(["--port", "0"]) == 2
    assert "$PICK_CONSOLE_TOKEN must be at least 16 characters" in capsys.readouterr().err


def test_a_port_in_use_is_a_message(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["--port", str(port), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert f"cannot listen on 127.0.0.1:{port}" in err and "another console" in err


def test_an_unwritable_record_path_is_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["--port", "0", "--record", str(blocker / "sub" / "x.rrd")]) == 2
    assert "cannot record to" in capsys.readouterr().err
    assert main(["--port", "0", "--record", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["--port", "0", "--record", "/dev/full"]) == 2
    assert "not a regular file" in capsys.readouterr().err


@pytest.mark.skipif(OPENSSL is None, reason="needs the openssl command line for a self-signed certificate")
def test_bad_certificate_files_are_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cert, key = self_signed_certificate(tmp_path, "one")
    _, other_key = self_signed_certificate(tmp_path, "two")
    encrypted = tmp_path / "encrypted.key"
    assert OPENSSL is not None
    subprocess.run([OPENSSL, "pkey", "-in", str(key), "-aes256", "-passout", "pass:secret", "-out", str(encrypted)],
                   check=True, capture_output=True, timeout=30)
    cases = [
        ([str(tmp_path / "missing.crt"), str(key)], f"--certfile {tmp_path / 'missing.crt'}: no such file"),
        ([str(cert), str(tmp_path / "missing.key")], "--keyfile"),
        ([str(tmp_path), str(key)], "is a directory"),
        ([str(key), str(key)], "is not a PEM certificate"),
        ([str(cert), str(cert)], "is not a PEM private key"),
        ([str(cert), str(other_key)], "is not the key of the certificate"),
        ([str(cert), str(encrypted)], "is encrypted"),
    ]
    for (certfile, keyfile), message in cases:
        assert main(["--port", "0", "--no-record", "--certfile", certfile, "--keyfile", keyfile]) == 2, message
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1, err


def test_the_bind_rule() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("127.5.6.7") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("::") and not is_loopback("192.168.1.10")
    assert bind_problem("127.0.0.1", None) is None  # this machine only: allowed without a token
    assert bind_problem("0.0.0.0", "a" * 32) is None
    problem = bind_problem("0.0.0.0", None)
    assert problem is not None and "without a token" in problem
    assert token_problem("x" * 15, "--token") is not None and token_problem("x" * 16, "--token") is None


def test_replay_bad_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "x.rrd"), "--web-port", "70000"]) == 2
    assert "--web-port must be between 0 and 65535" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "x.rrd"), "--bind", "no such host!"]) == 2
    assert "is not an IP address" in capsys.readouterr().err
    assert main(["recover", str(tmp_path / "missing.rrd")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["replay"]) == 2  # argparse: the file is required
    assert "required" in capsys.readouterr().err


def test_replay_web_binds_loopback_unless_asked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from recordings import SessionRecorder

    path = tmp_path / "r.rrd"
    with SessionRecorder(path) as rec:
        rec.log_event("hello")
    commands: list[list[str]] = []
    monkeypatch.setattr(cli.subprocess, "call", lambda command: commands.append(command) or 0)
    assert main(["replay", str(path), "--web"]) == 0
    assert main(["replay", str(path), "--web", "--bind", "0.0.0.0", "--web-port", "0"]) == 0
    first, second = commands
    assert first[first.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in first
    assert second[second.index("--bind") + 1] == "0.0.0.0" and second[second.index("--web-viewer-port") + 1] == "0"


def test_help_lists_the_new_flags() -> None:
    done = subprocess.run([sys.executable, "-m", "console", "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    for flag in ("--token", "--no-token", "--max-viewers", "--host", "--certfile FILE", "--keyfile FILE"):
        assert flag in done.stdout
    assert "HTTPS" in done.stdout and "Secure" in done.stdout
    replay = subprocess.run([sys.executable, "-m", "console", "replay", "--help"], capture_output=True, text=True, timeout=60)
    assert "--bind" in replay.stdout and "127.0.0.1" in replay.stdout
    recover = subprocess.run([sys.executable, "-m", "console", "recover", "--help"], capture_output=True, text=True, timeout=60)
    assert recover.returncode == 0 and "verify" in recover.stdout


def test_no_white_balance_reaches_the_session_and_the_ros_commands() -> None:
    from console.session import SessionConfig
    from ros.cli import build_detect_parser, build_pick_parser, build_sim_parser

    def checked(argv: list[str]) -> SessionConfig:
        args = cli.build_serve_parser().parse_args(argv)
        problem, _ = cli.serve_problem(args, {})
        assert problem is None
        return cli.session_config(args, None)

    assert checked([]).white_balance is True
    assert checked(["--no-white-balance", "--seed", "4"]) == SessionConfig(seed=4, white_balance=False)
    for build, required in ((build_sim_parser, []), (build_detect_parser, []), (build_pick_parser, ["the red mug"])):
        assert build().parse_args([*required, "--no-white-balance"]).no_white_balance is True
        assert build().parse_args(required).no_white_balance is False
