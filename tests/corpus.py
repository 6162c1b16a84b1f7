"""The Reference-FMUs corpus (``../shared/hosts/reference-fmus``, hosts/README.md) as the tests use it:
where it is, the mark that skips a test without it, and one mixed system built from it."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "hosts" / "reference-fmus"
needs_corpus = pytest.mark.skipif(not (CORPUS / "3.0").is_dir() or not (CORPUS / "2.0").is_dir(),
                                  reason=f"Reference-FMUs corpus not found at {CORPUS} (hosts/README.md)")

# FMI 3.0 VanDerPol -> FMI 2.0 Feedthrough -> FMI 3.0 Feedthrough (resources/<name>.fmu, copied by each test)
MIXED_SSD = """<?xml version='1.0' encoding='UTF-8'?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="mixed">
  <ssd:System name="mixed">
    <ssd:Elements>
      <ssd:Component name="Oscillator" type="application/x-fmu-sharedlibrary" source="resources/VanDerPol.fmu">
        <ssd:Connectors><ssd:Connector name="x0" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="Through2" type="application/x-fmu-sharedlibrary" source="resources/Feedthrough2.fmu">
        <ssd:Connectors>
          <ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="Float64_continuous_output" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="Through3" type="application/x-fmu-sharedlibrary" source="resources/Feedthrough.fmu">
        <ssd:Connectors>
          <ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="Float64_continuous_output" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="Oscillator" startConnector="x0" endElement="Through2"
                      endConnector="Float64_continuous_input"/>
      <ssd:Connection startElement="Through2" startConnector="Float64_continuous_output" endElement="Through3"
                      endConnector="Float64_continuous_input"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


def copy_mixed_fmus(folder: Path, versions: tuple[str, str, str] = ("3.0", "2.0", "3.0")) -> Path:
    """The mixed system's FMUs into ``folder``: VanDerPol, Feedthrough2 (the Feedthrough renamed) and
    Feedthrough, of the FMI versions given in that order."""
    shutil.copy(CORPUS / versions[0] / "VanDerPol.fmu", folder)
    shutil.copy(CORPUS / versions[1] / "Feedthrough.fmu", folder / "Feedthrough2.fmu")
    shutil.copy(CORPUS / versions[2] / "Feedthrough.fmu", folder)
    return folder


def mixed_scenario(folder: Path, name: str, record: list[str], engine: str, step: float, stop: float,
                   experiment: str = "", tables: str = "") -> Path:
    """The mixed system's SSD and a one-case scenario on it in ``folder`` (``experiment``: more lines of
    its [experiment] table; ``tables``: more tables after it)."""
    (folder / "mixed.ssd").write_text(MIXED_SSD, encoding="utf-8")
    path = folder / "mixed.toml"
    path.write_text(f"""record = {record!r}

[scenario]
name = "{name}"
description = "FMI 3.0 VanDerPol into an FMI 2.0 Feedthrough into an FMI 3.0 Feedthrough"
system = "mixed.ssd"

[experiment]
stop_time = {stop}
step = {step}
coupling = "jacobi"
engine = "{engine}"
{experiment}
{tables}
[components.Oscillator]
parameters = {{ mu = 2.0 }}

[[cases]]
name = "only"
""", encoding="utf-8")
    return path
