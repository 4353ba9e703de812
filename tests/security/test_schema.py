"""The OpenAPI document matches what the server returns.

On ``b800256`` schemathesis (``--checks all``) found 36 failures: FastAPI's 422 bodies
contradicted the declared ``ErrorOut``, status codes were undocumented, and 405s named the
wrong methods in ``Allow``. The targeted tests below pin each fix; the last one is a
bounded schemathesis run of every check against the live server (``coopsar serve``), with
one documented exclusion in ``schemathesis.toml`` (422 accepted for schema-valid requests
the domain refuses).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from coopsar.scenario import shipped_scenario
from tests.web.server_proc import OPERATOR, ServerProcess, write_config

pytestmark = pytest.mark.integration

CONFIG = Path(__file__).with_name("schemathesis.toml")
MAX_EXAMPLES = 30
SEED = 20


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("schema")


@pytest.fixture(scope="module")
def served(workdir: Path) -> Iterator[ServerProcess]:
    """The server on a private copy of the scenario: the fuzzer saves and loads scenario files."""
    scenario = workdir / "scenarios" / "sapience.json"
    scenario.parent.mkdir()
    shutil.copy(shipped_scenario("sapience"), scenario)
    srv = ServerProcess(write_config(workdir / "config.json", scenario=str(scenario))).start()
    yield srv
    srv.stop()


def _call(srv: ServerProcess, method: str, path: str, **kw: object) -> httpx.Response:
    return httpx.request(method, srv.url + path, headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=30, **kw)  # type: ignore[arg-type]


def test_validation_errors_are_error_out(served: ServerProcess) -> None:
    r = _call(served, "POST", "/api/scenario/nodes", json={"position": "up"})
    body = r.json()
    assert r.status_code == 422 and isinstance(body["detail"], str)
    assert body["problems"] and all(set(p) == {"path", "message"} for p in body["problems"])
    assert any(p["path"] == "body.position" for p in body["problems"])


def test_coordinates_are_not_coerced(served: ServerProcess) -> None:
    for position in ([0, 0, False], ["1", 0, 1]):
        r = _call(served, "POST", "/api/scenario/nodes", json={"position": position, "kind": "waypoint"})
        assert r.status_code == 422 and "body.position" in r.json()["detail"], r.text


def test_405_allow_lists_every_method_of_the_path(served: ServerProcess) -> None:
    r = _call(served, "OPTIONS", "/api/missions")
    assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD, POST"
    r = _call(served, "PUT", "/api/uavs/land-all")
    assert r.status_code == 405 and r.headers["allow"] == "POST"


def test_a_method_matching_only_another_routes_template_is_a_405(served: ServerProcess) -> None:
    """``POST /api/missions/{id}/events`` fits ``POST /{id}/{action}`` only by its template."""
    r = _call(served, "POST", "/api/missions/m1/events")
    assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD"
    r = _call(served, "POST", "/api/missions/m1/bogus")  # no route at all: a 422 naming the action
    assert r.status_code == 422 and "path.action" in r.json()["detail"]


def test_every_error_response_is_documented_as_error_out(served: ServerProcess) -> None:
    doc = _call(served, "GET", "/openapi.json").json()
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    for path, item in doc["paths"].items():
        for method, op in item.items():
            responses = op["responses"]
            if path != "/api/health":
                assert "401" in responses, (method, path)
            if "requestBody" in op:
                assert {"400", "422"} <= set(responses), (method, path)
            for code, resp in responses.items():
                if code.startswith("4"):
                    schema = resp["content"]["application/json"]["schema"]
                    assert schema == {"$ref": "#/components/schemas/ErrorOut"}, (method, path, code)


def test_schemathesis_all_checks_find_nothing(served: ServerProcess, workdir: Path) -> None:
    """A bounded run of every schemathesis check and phase (about 2,000 cases, well under a minute alone)."""
    argv = [str(Path(sys.executable).with_name("schemathesis")), "--config-file", str(CONFIG), "run"]
    argv += [f"{served.url}/openapi.json", "--checks", "all", "-H", f"Authorization: Bearer {OPERATOR}"]
    argv += ["--max-examples", str(MAX_EXAMPLES), "--seed", str(SEED), "--request-timeout", "30", "--no-color"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=540, cwd=workdir)  # its cache stays there
    out = r.stdout + r.stderr
    cases = re.search(r"(\d+) generated", out)
    assert cases is not None and int(cases.group(1)) >= 500, out[-3000:]
    print(f"schemathesis: {cases.group(0)} cases; {out.strip().splitlines()[-1]}")
    assert r.returncode == 0, out[-6000:]
