"""The Python side of the worker protocol against the real physeme-worker binary."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from physeme.errors import PhysemeError
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import (
    WorkerDiedError,
    WorkerProcess,
    WorkerRequestError,
    WorkerStartError,
    WorkerTimeoutError,
)
from physeme.worker.framing import encode_frame, encode_varint
from physeme.worker.process import ping


@pytest.fixture
def worker() -> Iterator[WorkerProcess]:
    process = WorkerProcess(WorkerSettings(request_timeout_s=10))
    yield process
    process.close()


def test_hello_reports_worker_and_library_versions(worker: WorkerProcess) -> None:
    info = worker.start()
    assert info.schema_version == pb.SCHEMA_VERSION_CURRENT
    assert info.worker_version
    assert info.pid == worker.pid
    for library in (
        "eigen",
        "ceres",
        "cholmod",
        "tetgen",
        "openmesh",
        "pcl",
        "openexr",
        "tbb",
    ):
        assert info.libraries.get(library), library


def test_ping_round_trips_payload(worker: WorkerProcess) -> None:
    times = ping(worker, count=5, payload_bytes=4096)
    assert len(times) == 5
    reply = worker.request(pb.Ping(nonce=77, payload=b"\x00\xffabc"))
    assert reply.pong.nonce == 77 and reply.pong.payload == b"\x00\xffabc"
    assert reply.pong.uptime_s > 0


def test_large_message_round_trips(worker: WorkerProcess) -> None:
    payload = bytes(range(256)) * (8 << 10)  # 2 MiB
    reply = worker.request(pb.Ping(nonce=1, payload=payload))
    assert reply.pong.payload == payload


def test_garbage_frame_gets_an_error_and_the_worker_keeps_serving(
    worker: WorkerProcess,
) -> None:
    worker.start()
    worker.send_raw(encode_frame(b"\xff\xfe definitely not protobuf \x00"))
    reply = worker.receive_any(timeout=10)
    assert reply.HasField("error")
    assert reply.error.code == pb.Error.MALFORMED_MESSAGE
    assert not reply.error.fatal
    assert "not a valid Envelope" in reply.error.message
    assert worker.request(pb.Ping(nonce=3)).pong.nonce == 3


def test_truncated_message_ends_the_worker_with_a_clear_error() -> None:
    worker = WorkerProcess(WorkerSettings(request_timeout_s=10), restart_on_death=False)
    worker.start()
    frame = encode_frame(
        pb.Envelope(
            schema_version=1, request_id=9, ping=pb.Ping(payload=b"x" * 100)
        ).SerializeToString()
    )
    worker.send_raw(frame[: len(frame) // 2])
    # Closing stdin makes the cut final: the worker sees the stream end mid-frame.
    assert worker._process is not None and worker._process.popen.stdin is not None
    worker._process.popen.stdin.close()
    reply = worker.receive_any(timeout=10)
    assert reply.error.code == pb.Error.TRUNCATED_MESSAGE
    assert reply.error.fatal
    with pytest.raises(WorkerDiedError) as died:
        worker.receive_any(timeout=10)
    assert died.value.returncode == 3
    assert "mid-message" in died.value.stderr_tail
    with pytest.raises(WorkerDiedError):
        worker.request(pb.Ping(nonce=1))  # restart_on_death=False: no silent respawn
    # A new worker can be started after it.
    with WorkerProcess(WorkerSettings(request_timeout_s=10)) as fresh:
        assert fresh.request(pb.Ping(nonce=5)).pong.nonce == 5


def test_oversize_length_prefix_is_rejected_without_allocation() -> None:
    worker = WorkerProcess(
        WorkerSettings(request_timeout_s=10, max_message_bytes=1 << 20)
    )
    old_pid = worker.start().pid
    worker.send_raw(encode_varint(1 << 60))
    reply = worker.receive_any(timeout=10)
    assert reply.error.code == pb.Error.FRAME_TOO_LARGE
    assert "limit" in reply.error.message
    with pytest.raises(WorkerDiedError):
        worker.receive_any(timeout=10)
    # restart_on_death (default): the next request transparently gets a new process.
    assert worker.request(pb.Ping(nonce=2)).pong.nonce == 2
    assert worker.pid != old_pid
    assert worker.restarts == 1
    worker.close()


def test_unknown_body_is_a_typed_error(worker: WorkerProcess) -> None:
    with pytest.raises(WorkerRequestError) as err:
        worker.request(pb.Pong(nonce=1))  # a reply type is not a request
    assert err.value.code == "UNKNOWN_REQUEST"
    assert not err.value.fatal
    assert worker.request(pb.Ping(nonce=4)).pong.nonce == 4


def test_killed_worker_raises_died_then_restarts(worker: WorkerProcess) -> None:
    first_pid = worker.start().pid
    worker.kill()
    reply = worker.request(pb.Ping(nonce=8))
    assert reply.pong.nonce == 8
    assert worker.pid != first_pid and worker.restarts == 1


def test_timeout_kills_a_silent_worker() -> None:
    # A hung worker: the real one, frozen with SIGSTOP after its handshake.
    worker = WorkerProcess(WorkerSettings(request_timeout_s=10))
    pid = worker.start().pid
    os.kill(pid, signal.SIGSTOP)
    started = time.monotonic()
    with pytest.raises(WorkerTimeoutError):
        worker.request(pb.Ping(nonce=1), timeout=0.5)
    assert time.monotonic() - started < 5
    assert not worker.alive()
    assert worker.request(pb.Ping(nonce=2)).pong.nonce == 2  # a fresh process
    worker.close()


def test_missing_binary_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(PhysemeError) as err:
        WorkerProcess(WorkerSettings(binary=tmp_path / "nope"))
    assert "physeme-worker not found" in str(err.value)


def test_binary_that_is_not_a_worker_fails_the_handshake(tmp_path: Path) -> None:
    fake = tmp_path / "fake-worker"
    fake.write_text("#!/bin/sh\necho 'I am not a worker' >&2\nexit 7\n")
    fake.chmod(0o755)
    with pytest.raises(WorkerStartError) as err:
        WorkerProcess(WorkerSettings(binary=fake, start_timeout_s=5)).start()
    assert "exit status 7" in str(err.value)
    assert "I am not a worker" in str(err.value)
