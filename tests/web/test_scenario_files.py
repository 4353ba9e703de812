"""Loading and saving scenario files by name: names a file system cannot hold are refused clearly."""

from __future__ import annotations

import pytest

from tests.web.conftest import Api

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("route", ["/api/scenario/load", "/api/scenario/save"])
def test_a_file_name_too_long_for_the_disk_is_a_422_that_says_so(api: Api, route: str) -> None:
    name = "T\u0330\u033a" * 80 + ".json"  # 80 characters with combining marks: 400 bytes in UTF-8
    r = api.post(route, {"name": name})
    assert r.status_code == 422, r.text
    assert "bytes in UTF-8; at most 200" in r.text
    assert api.get("/api/scenario").status_code == 200  # the server goes on


def test_an_unknown_file_is_a_404_naming_it(api: Api) -> None:
    r = api.post("/api/scenario/load", {"name": "no-such-building.json"})
    assert r.status_code == 404 and "no-such-building.json" in r.text
