"""Property-based fuzzing of the whole OpenAPI: no input makes the server answer 5xx.

Schemathesis (4.x, Python API) reads /openapi.json from the live uvicorn server and, for
every operation, generates 30 valid and 30 invalid requests (hypothesis, derandomized:
the same requests every run; no example database), sends them over HTTP and checks
``not_a_server_error``. Requests carry an admin token (so the handlers behind auth are
reached); the catalog is seeded and one job has results, so valid ids exist.

``PHYSEME_TEST_SCHEMATHESIS_COVERAGE=1`` also runs the CLI's coverage phase (boundary
values: huge numbers, NUL bytes, empty and very long strings, wrong types; ~550 requests
per database, too slow for the default run on two cores).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from physeme.jobs import FrameStatus
from physeme.store import FrameRow, create_job, upsert_frame_results
from sqlalchemy.orm import Session, sessionmaker

schemathesis = pytest.importorskip("schemathesis")
hypothesis = pytest.importorskip("hypothesis")

EXAMPLES_PER_MODE = 30


def _seed_job(sessions: sessionmaker[Session], seeded: Any) -> None:
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="fuzz",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
            capture_id=seeded.capture_id,
        )
        upsert_frame_results(
            session,
            [
                FrameRow(
                    job_id=job.id,
                    take_id=seeded.take_ids[0],
                    frame=frame,
                    status=FrameStatus.CONVERGED,
                    activations=[0.5] * 4,
                    jaw=[0.0, 0.0, 0.0],
                    head_pose=None,
                    marker_rms_mm=0.4,
                    marker_max_mm=0.9,
                    lm_iterations=2,
                    newton_iterations=5,
                    seconds=0.1,
                )
                for frame in range(5)
            ],
        )


def test_no_input_makes_a_server_error(
    live: Any, tokens: Any, seeded: Any, sessions: sessionmaker[Session]
) -> None:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis.errors import Unsatisfiable
    from schemathesis import GenerationMode
    from schemathesis.checks import not_a_server_error
    from schemathesis.core.failures import FailureGroup

    _seed_job(sessions, seeded)
    schema = schemathesis.openapi.from_url(f"{live.url}/openapi.json")
    auth = {"Authorization": f"Bearer {tokens.admin}"}
    sent: dict[str, int] = {}
    failures: list[str] = []

    def make_check(operation: Any, mode: Any, label: str) -> Any:
        @given(case=operation.as_strategy(generation_mode=mode))
        @settings(
            max_examples=EXAMPLES_PER_MODE,
            derandomize=True,
            database=None,
            deadline=None,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            sent[label] = sent.get(label, 0) + 1
            response = case.call(headers=auth, timeout=30)
            case.validate_response(response, checks=[not_a_server_error])

        return check

    for result in schema.get_all_operations():
        operation = result.ok()
        for mode in GenerationMode:
            label = f"{operation.method.upper()} {operation.path} ({mode.value})"
            try:
                make_check(operation, mode, label)()
            except Unsatisfiable:
                # No invalid request exists (an operation without parameters or body).
                assert mode is GenerationMode.NEGATIVE, label
            except (AssertionError, FailureGroup) as error:
                failures.append(f"{label}: {error!r}")  # all reported at the end
    assert not failures, "\n\n".join(failures)
    assert len(sent) >= 16, sent  # 9 operations, most in both modes
    assert sum(sent.values()) >= 200, sent


@pytest.mark.skipif(
    os.environ.get("PHYSEME_TEST_SCHEMATHESIS_COVERAGE", "") != "1",
    reason="slow; set PHYSEME_TEST_SCHEMATHESIS_COVERAGE=1",
)
def test_coverage_phase_finds_no_server_error(
    live: Any, tokens: Any, seeded: Any, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    _seed_job(sessions, seeded)
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "schemathesis"),
            "run",
            f"{live.url}/openapi.json",
            "--checks",
            "not_a_server_error",
            "--max-examples",
            str(EXAMPLES_PER_MODE),
            "--generation-deterministic",
            "--workers",
            "1",
            "--no-shrink",
            "--phases",
            "coverage,fuzzing",
            "--header",
            f"Authorization: Bearer {tokens.admin}",
            "--request-timeout",
            "10",
            "--no-color",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        cwd=tmp_path,
    )
    output = result.stdout[-6000:] + result.stderr[-2000:]
    assert result.returncode == 0, output
    assert "generated" in output and "passed" in output, output
