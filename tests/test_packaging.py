"""The project's metadata a packaging tool and a citing researcher read: the license in
``pyproject.toml`` is an SPDX string backed by the LICENSE file (the table form makes every
``pip install`` print a setuptools deprecation warning), and CITATION.cff cites the software
and the paper it reproduces."""

import re
import tomllib
from pathlib import Path

import pytest
import yaml

pytestmark = [pytest.mark.unit]

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_is_an_spdx_string_backed_by_the_license_file():
    project = PYPROJECT["project"]
    assert project["license"] == "MIT"  # PEP 639: a string, not {text = ...}
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in text
    # setuptools reads a PEP 639 license string from 77.0 on; older ones refuse it
    req = next(r for r in PYPROJECT["build-system"]["requires"] if r.startswith("setuptools"))
    major = int(re.search(r">=\s*(\d+)", req)[1])
    assert major >= 77, req
    assert not any(c.startswith("License ::") for c in project.get("classifiers", []))


def test_citation_cites_the_software_and_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["version"] == PYPROJECT["project"]["version"]
    assert cff["license"] == PYPROJECT["project"]["license"]
    assert cff["authors"] and all("name" in a or "family-names" in a for a in cff["authors"])
    paper = cff["preferred-citation"]
    assert paper["doi"] == "10.3390/electronics14163310"
    assert [a["family-names"] for a in paper["authors"]] == ["Chang", "Bai", "Wen", "Wei"]
    assert (paper["journal"], paper["volume"], paper["issue"], paper["start"], paper["year"]) \
        == ("Electronics", 14, 16, 3310, 2025)
    assert paper["doi"] in (ROOT / "README.md").read_text()
