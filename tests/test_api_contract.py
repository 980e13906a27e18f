"""The OpenAPI document is the API: a seeded, bounded Schemathesis run against the live API.

Real processes on loopback: a hub, the robot (MuJoCo), the control node, the recorder and the API
(uvicorn, with a token). Schemathesis (the ``st`` CLI, seed 15) generates schema-valid and
schema-invalid requests for every operation from ``/openapi.json`` and checks each answer: its
status documented for the route, the body matching the documented model (the error envelope for
every failure), content types and headers, schema-invalid requests refused, plus the two checks of
``tests/schemathesis_hooks.py`` (a schema-valid request is refused only for a documented robot rule;
never a 500, a 503 only as ``unavailable``). Issue 15, item 7: before, 404/409/400/401/503 were
answered but not documented, ``{"mode": "kinematic"}`` was schema-valid and refused, the effector
path parameter had no enum and FastAPI's parse errors had its bare ``{"detail": …}``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from seiko_teleop.server.nodes.harness import LocalStack, free_port

pytestmark = pytest.mark.timeout(400)
# A fixed number of cases per operation, not a time budget: ``--max-time`` repeats fuzzing until the
# time is spent, so the count measured the machine (369 cases on a quiet fast one, 157 on a slow one,
# 18 in a loaded CI run that then fuzzed 6 of the 15 operations). 10 per operation: 117 cases, every
# operation. Hypothesis's ``too_slow`` health check is a CPU-time check: off, for the same reason.
SEED, EXAMPLES, BUDGET_S = 15, 10, 280
TOKEN = "contract-" + uuid.uuid4().hex
CHECKS = ("status_code_conformance,content_type_conformance,response_headers_conformance,"
          "response_schema_conformance,negative_data_rejection,missing_required_header,unsupported_method,ignored_auth,"
          "robot_rules_only,no_server_fault")


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    with LocalStack(tmp_path_factory.mktemp("contract_logs")) as st:
        st.api_port = free_port()
        recordings = tmp_path_factory.mktemp("contract_recordings")
        st.start("robot")
        st.start("control")
        st.start("recorder", "--recordings-dir", str(recordings), "--no-meshes")
        saved, st.env = st.env, {**st.env, "SEIKO_API_TOKEN": TOKEN}
        st.start("api", "--port", str(st.api_port), "--recordings-dir", str(recordings))
        st.env = saved
        LocalStack.wait_port(st.api_port, 90)
        with st.client() as bus:
            st.wait_alive(bus, "robot", "control", "recorder", "api", timeout=90)
            st.wait_state(bus, lambda s: s["robot_link"] == "ok", timeout=90)
        yield st


def test_schemathesis_finds_no_difference_between_the_document_and_the_api(live_api, tmp_path):
    port = live_api.api_port
    tests_dir = str(Path(__file__).parent)
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "schemathesis_hooks",
           "PYTHONPATH": os.pathsep.join([tests_dir, str(Path(tests_dir).parent), os.environ.get("PYTHONPATH", "")])}
    st_cli = str(Path(sys.executable).parent / "st")
    t0 = time.monotonic()
    url = f"http://127.0.0.1:{port}/openapi.json"
    run = subprocess.run([st_cli, "run", url, "-H", f"Authorization: Bearer {TOKEN}",
                          "--checks", CHECKS, "--phases", "examples,fuzzing", "--suppress-health-check", "too_slow",
                          "-n", str(EXAMPLES), "--seed", str(SEED), "--workers", "1", "--warnings", "off",
                          "--output-truncate", "false", "--no-color"],
                         capture_output=True, text=True, timeout=BUDGET_S, env=env, cwd=tmp_path)
    wall = time.monotonic() - t0
    out = run.stdout + run.stderr
    cases = re.search(r"(\d+) generated", out)
    print(out[-3000:])
    print(f"schemathesis: {cases.group(1) if cases else '?'} cases in {wall:.1f} s")
    assert run.returncode == 0, out[-8000:]
    assert cases and 110 <= int(cases.group(1)) <= 130, out[-2000:]
    assert re.search(r"Tested: 15\b", out), out[-2000:]              # every operation fuzzed
