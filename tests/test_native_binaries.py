"""The native FMUs' binaries, read as a host's loader reads them, and the toolchain that makes them.

For every native FMU (tests/conftest.py: ``native_fmu_dir``) and platform folder:

- format and architecture: linux64 an ELF x86-64 shared object, win64 a PE32+ x86-64 DLL, darwin64
  ONE universal Mach-O dylib with an x86_64 and an arm64 slice (an Apple-silicon host loads the
  arm64 slice natively; the Reference-FMUs ship only x86_64 for FMI 2.0);
- imports: nothing but the operating system and its C runtime (libc/libm; KERNEL32 and the
  Universal C Runtime's api-ms-win-crt-*; libSystem), never python*, libstdc++, libgcc_s,
  vcruntime or msvcp; on linux64 no GLIBC symbol version newer than 2.17;
- exports: every FMI 2.0 co-simulation function, and nothing else;
- the linux64 binary runs in the C host (native/fmu_host.c) with no Python on the loader's path
  and gives fmpy's values.

And the toolchain itself (mrcosim.native.toolchain) on a small C file: only FMI2_Export'ed functions
are visible, the same sources give the same bytes from any folder, no build folder appears in a
binary, a compile error carries the compiler's diagnostics, the universal Mach-O layout is as
<mach-o/fat.h> says, and -ffp-contract=off leaves no fused multiply-add in the arm64 slice.
"""
from __future__ import annotations

import re
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from mrcosim.exchange import compliance
from mrcosim.native import toolchain
from mrcosim.build import all_specs
from mrcosim.native.toolchain import FMI2_CS_FUNCTIONS, FMI2_ME_FUNCTIONS, ToolchainError, binary_info, compile_shared

FMU_NAMES = sorted(all_specs())

PLATFORM_FOLDERS = ("linux64", "win64", "darwin64")
SUFFIX = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}
EXPECTED_FORMAT = {"linux64": ("ELF", ["x86_64"]), "win64": ("PE32+", ["x86_64"]),
                   "darwin64": ("Mach-O", ["x86_64", "arm64"])}
# What each platform provides without installing anything.
ALLOWED_IMPORTS = {
    "linux64": re.compile(r"(libc\.so\.6|libm\.so\.6)\Z"),
    "win64": re.compile(r"(kernel32\.dll|api-ms-win-crt-[a-z]+-l1-1-0\.dll)\Z", re.IGNORECASE),
    "darwin64": re.compile(r"/usr/lib/libSystem\.B\.dylib\Z"),
}
FORBIDDEN_IMPORTS = re.compile(r"python|libstdc\+\+|libgcc|vcruntime|msvcp|libwinpthread|libc\+\+", re.IGNORECASE)
CASES = [(name, platform) for name in FMU_NAMES for platform in PLATFORM_FOLDERS]
IDS = [f"{n}-{p}" for n, p in CASES]


def _headers() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


class Unpacked(dict):
    """name -> folder of the unpacked native FMU, unpacked on first use."""

    def __init__(self, fmu_dir: Path, root: Path):
        super().__init__()
        self.fmu_dir, self.root = fmu_dir, root

    def __missing__(self, name: str) -> Path:
        with zipfile.ZipFile(self.fmu_dir / f"{name}.fmu") as zf:
            zf.extractall(self.root / name)
        self[name] = self.root / name
        return self[name]


@pytest.fixture(scope="module")
def unpacked(native_fmu_dir, tmp_path_factory) -> Unpacked:
    return Unpacked(native_fmu_dir, tmp_path_factory.mktemp("native-unpacked"))


def _binary(unpacked, name: str, platform: str) -> Path:
    md = read_model_description(str(unpacked[name] / "modelDescription.xml"))
    return unpacked[name] / "binaries" / platform / f"{md.coSimulation.modelIdentifier}{SUFFIX[platform]}"


# ------------------------------------------------------------------ every native FMU, every platform

@pytest.mark.parametrize("name,platform", CASES, ids=IDS)
def test_format_and_architecture(unpacked, name, platform):
    info = binary_info(_binary(unpacked, name, platform))
    fmt, archs = EXPECTED_FORMAT[platform]
    assert (info.format, sorted(info.architectures)) == (fmt, sorted(archs))
    assert info.is_shared_library
    assert info.universal == (platform == "darwin64")


@pytest.mark.parametrize("name,platform", CASES, ids=IDS)
def test_imports_only_the_operating_system_and_its_c_runtime(unpacked, name, platform):
    info = binary_info(_binary(unpacked, name, platform))
    assert info.imports, "a binary that imports nothing is not what the toolchain makes"
    assert [lib for lib in info.imports if FORBIDDEN_IMPORTS.search(lib)] == []
    assert [lib for lib in info.imports if not ALLOWED_IMPORTS[platform].match(lib)] == []


@pytest.mark.parametrize("name", FMU_NAMES)
def test_linux64_needs_glibc_2_17_at_most(unpacked, name):
    info = binary_info(_binary(unpacked, name, "linux64"))
    assert info.glibc_max is not None and info.glibc_max <= toolchain.GLIBC_BASELINE, info.glibc_max


@pytest.mark.parametrize("name", FMU_NAMES)
def test_darwin64_minimum_macos(unpacked, name):
    info = binary_info(_binary(unpacked, name, "darwin64"))
    assert info.min_os == {"x86_64": "10.13", "arm64": "11.0"}


@pytest.mark.parametrize("name,platform", CASES, ids=IDS)
def test_exports_every_fmi2_cosimulation_function_and_nothing_else(unpacked, name, platform):
    info = binary_info(_binary(unpacked, name, platform))
    both = set(FMI2_CS_FUNCTIONS) | set(FMI2_ME_FUNCTIONS)   # one binary, both interfaces
    assert sorted(both - set(info.exports)) == []
    assert sorted(set(info.exports) - both) == []
    assert info.other_exports == []


HOST_SETTINGS = {   # a stateful variant where there is one: the C host run exercises the integration
    "Road": {"roughness_class": "D", "seed": 7},
    "Vehicle": {"road_height": 0.01, "road_velocity": 0.1, "damper_force": 80.0,
                "damper_force_velocity_gradient": 1500.0},
    "Damper": {"variant": "bouc_wen", "suspension_deflection": 0.002, "suspension_velocity": 0.05,
               "current": 0.2},
    "Controller": {"variant": "improved_fuzzy", "body_acceleration": 0.8, "body_velocity": 0.12,
                   "wheel_velocity": -0.05, "suspension_deflection": 0.004, "suspension_velocity": 0.17},
    "Actuator": {},
}


def test_host_settings_cover_every_fmu():
    assert sorted(HOST_SETTINGS) == FMU_NAMES


@pytest.mark.parametrize("name", FMU_NAMES)
def test_linux64_binary_runs_in_the_c_host_without_python(native_fmu_dir, c_host, tmp_path, name):
    fmu = native_fmu_dir / f"{name}.fmu"
    md = read_model_description(str(fmu))
    assert compliance.is_native(md)   # so run_c_host gives the host no path to libpython
    env = compliance.python_free_env()
    assert "LD_LIBRARY_PATH" not in env or sys.base_prefix not in env["LD_LIBRARY_PATH"]
    rows, outputs = compliance.run_c_host(c_host, fmu, HOST_SETTINGS[name], 0.05, 0.01, tmp_path)
    assert rows.shape == (6, 1 + len(outputs)) and np.all(np.isfinite(rows))
    reference = _fmpy_fixed_steps(fmu, HOST_SETTINGS[name], outputs, 5, 0.01, tmp_path)
    np.testing.assert_array_equal(rows[:, 1:], reference)   # the same binary, the same calls: the same bits


def _fmpy_fixed_steps(fmu: Path, settings: dict, outputs: list[str], n: int, step: float, tmp_path: Path):
    """The C host's calls through fmpy: doStep(k*step, step), outputs before each step and after the last.

    (fmpy.simulate_fmu passes step sizes (k+1)*h - k*h, which differ from h in the last bit, and the
    Vehicle's sub-steps follow the step size, so it is not the comparison for bit equality.)
    """
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), unzipdir=str(tmp_path / "fmpy")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fmpy")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    for key, value in compliance.with_codes(md, settings).items():
        var = variables[key]
        setter = {"Real": slave.setReal, "Integer": slave.setInteger, "String": slave.setString}[var.type]
        setter([var.valueReference], [value])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    vrs = [variables[o].valueReference for o in outputs]
    rows = []
    for k in range(n + 1):
        rows.append(slave.getReal(vrs))
        if k < n:
            slave.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
    slave.terminate()
    slave.freeInstance()
    return np.array(rows)


# ------------------------------------------------------------------ the toolchain on a small file

SMALL_C = r"""
#include <math.h>
#include "fmi2Functions.h"
static double twice(double x) { return 2.0 * x; }
double visible_only_by_mistake(double x);
double visible_only_by_mistake(double x) { return sin(x); }
FMI2_Export const char *fmi2GetVersion(void) { return twice(tanh(0.5)) > 0.0 ? "2.0" : "?"; }
FMI2_Export const char *fmi2GetTypesPlatform(void) { return visible_only_by_mistake(0.0) == 0.0 ? "default" : "?"; }
"""
TOOLCHAIN_PLATFORMS = ("linux64", "win64", "darwin64", "host")


def _small(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "small.c").write_text(SMALL_C, encoding="utf-8")
    return folder / "small.c"


@pytest.mark.parametrize("platform", TOOLCHAIN_PLATFORMS)
def test_toolchain_exports_only_what_fmi2_export_marks(tmp_path, platform):
    out = compile_shared([_small(tmp_path / "src")], tmp_path / f"small{toolchain.SUFFIX[platform]}", platform,
                         include_dirs=[_headers()])
    info = binary_info(out)
    assert info.exports == ["fmi2GetTypesPlatform", "fmi2GetVersion"]
    assert info.other_exports == []   # visible_only_by_mistake stays hidden (-fvisibility=hidden)
    key = "linux64" if platform == "host" else platform
    assert [lib for lib in info.imports if not ALLOWED_IMPORTS[key].match(lib)] == []


@pytest.mark.parametrize("platform", TOOLCHAIN_PLATFORMS)
def test_toolchain_output_is_the_same_bytes_from_any_folder(tmp_path, platform):
    first_dir, second_dir = tmp_path / "a", tmp_path / "somewhere" / "else" / "entirely"
    suffix = toolchain.SUFFIX[platform]
    first = compile_shared([_small(first_dir)], first_dir / f"small{suffix}", platform,
                           include_dirs=[_headers()], defines={"UNUSED_FLAG": "1"}).read_bytes()
    second = compile_shared([_small(second_dir)], second_dir / f"small{suffix}", platform,
                            include_dirs=[_headers()], defines={"UNUSED_FLAG": "1"}).read_bytes()
    assert first == second
    for folder in (str(tmp_path).encode(), b"mrcosim-cc-"):
        assert folder not in first


def test_toolchain_compile_error_carries_the_diagnostics(tmp_path):
    source = tmp_path / "broken.c"
    source.write_text("int f(void) { int unused_here; return 0; }\n", encoding="utf-8")
    with pytest.raises(ToolchainError) as info:
        compile_shared([source], tmp_path / "broken.so", "host")
    assert "unused_here" in str(info.value) and "broken.c" in str(info.value)
    assert not (tmp_path / "broken.so").exists()


def test_toolchain_rejects_an_unknown_platform_and_missing_sources(tmp_path):
    with pytest.raises(ToolchainError, match="unknown platform 'win32'"):
        compile_shared([_small(tmp_path)], tmp_path / "x.dll", "win32")
    with pytest.raises(ToolchainError, match="not found"):
        compile_shared([tmp_path / "nothing.c"], tmp_path / "x.so", "host")


def test_universal_macho_layout(tmp_path):
    out = compile_shared([_small(tmp_path / "src")], tmp_path / "small.dylib", "darwin64", include_dirs=[_headers()])
    data = out.read_bytes()
    magic, n = struct.unpack_from(">II", data)
    assert (magic, n) == (toolchain.FAT_MAGIC, 2)
    slices = [struct.unpack_from(">iiIII", data, 8 + 20 * k) for k in range(n)]
    assert [s[0] for s in slices] == [toolchain.CPU_TYPE_X86_64, toolchain.CPU_TYPE_ARM64]
    end = 8 + 20 * n
    for cputype, _, offset, size, align in slices:
        assert align == toolchain.FAT_ALIGN and offset % (1 << align) == 0 and offset >= end
        assert struct.unpack_from("<II", data, offset) == (toolchain.MH_MAGIC_64, cputype)
        end = offset + size
    assert end == len(data)
    with pytest.raises(ToolchainError, match="same CPU type"):
        toolchain.write_fat_macho([data[slices[0][2]:slices[0][2] + slices[0][3]]] * 2)


FMA_BAIT = r"""
#include "fmi2Functions.h"
double axpy(double a, double b, double c);
double axpy(double a, double b, double c) { return a * b + c; }
FMI2_Export const char *fmi2GetVersion(void) { return axpy(1.0, 2.0, 3.0) > 0.0 ? "2.0" : "?"; }
"""


def _arm64_fused_multiply_adds(dylib: Path) -> int:
    """FMADD/FMSUB/FNMADD/FNMSUB words (A64 floating-point data-processing, 3 source) in the arm64 __text."""
    from macholib import mach_o
    from macholib.MachO import MachO
    macho = MachO(str(dylib))
    header = next(h for h in macho.headers if h.header.cputype == toolchain.CPU_TYPE_ARM64)
    data = dylib.read_bytes()
    count = 0
    for lc, _, sections in header.commands:
        if lc.cmd != mach_o.LC_SEGMENT_64:
            continue
        for section in sections:
            if section.sectname.rstrip(b"\0") == b"__text":
                start = header.offset + section.offset
                words = struct.unpack_from(f"<{section.size // 4}I", data, start)
                count += sum(1 for w in words if w & 0xFF000000 == 0x1F000000)
    return count


def test_no_fused_multiply_add_in_the_arm64_slice(tmp_path):
    source = tmp_path / "fma.c"
    source.write_text(FMA_BAIT, encoding="utf-8")
    ours = compile_shared([source], tmp_path / "ours.dylib", "darwin64", include_dirs=[_headers()])
    assert _arm64_fused_multiply_adds(ours) == 0
    # the control: the same function with contraction allowed does get an fmadd, so the scan can see one
    fused = tmp_path / "fused.dylib"
    done = subprocess.run([*toolchain.zig_command(), "cc", "-target", "aarch64-macos.11.0", "-shared", "-O2",
                           "-ffp-contract=fast", f"-I{_headers()}", "-o", str(fused), str(source)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert _arm64_fused_multiply_adds(fused) >= 1
