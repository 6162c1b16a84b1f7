"""Compile C99 sources into an FMU's shared library for each FMI 2.0 platform, and read binaries back.

``compile_shared(sources, out, platform, include_dirs=..., defines=...)``
builds one shared library:

==========  ==========================================  =====================================
platform    compiler                                    result
==========  ==========================================  =====================================
linux64     ``python -m ziglang cc -target              ELF x86-64 ``.so`` against glibc 2.17
            x86_64-linux-gnu.2.17``                     symbol versions (CentOS 7 era); NEEDED
                                                        only libc.so.6 and libm.so.6
win64       ``-target x86_64-windows-gnu``              PE32+ x86-64 DLL; imports KERNEL32.dll
                                                        and the Universal C Runtime
                                                        (api-ms-win-crt-*.dll: part of
                                                        Windows 10 and later; Windows 7/8.1
                                                        need update KB2999226). Zig's mingw
                                                        links UCRT, not msvcrt.dll; no
                                                        vcruntime/msvcp
darwin64    ``-target x86_64-macos.10.13`` and          ONE universal (fat) Mach-O ``.dylib``
            ``-target aarch64-macos.11.0``              with both slices, written here
                                                        (``write_fat_macho``); links only
                                                        /usr/lib/libSystem.B.dylib
host        the system ``cc``                           for tests on this machine
==========  ==========================================  =====================================

Flags on every platform: ``-std=c99 -pedantic -O2 -ffp-contract=off -Wall -Wextra
-Werror -fvisibility=hidden``. ``-ffp-contract=off`` keeps a*b+c as two
rounded operations (no fused multiply-add), so every platform computes the
same doubles as the Python flavour. ``-fvisibility=hidden`` leaves exported
only what the FMI headers mark ``FMI2_Export`` (``fmi2Functions.h``:
``__attribute__((visibility("default")))`` with GCC/Clang, and
``__declspec(dllexport)`` on Windows, where a DLL with any dllexport
exports nothing else).

Deterministic output: no debug information (``-g0``), symbols stripped
(``-s``), every source and include folder and the build folder mapped to
"." (``-ffile-prefix-map``), the Mach-O install name is the file name, and
lld writes the PE timestamp as a hash of the content; the same sources give
the same bytes from any folder (``tests/test_native_binaries.py``).

Zig builds its libc stubs and CRT objects for a target on first use and
caches them (``~/.cache/zig``, or ``ZIG_GLOBAL_CACHE_DIR``): measured on
this machine (2 shared cores, fresh cache), see docs/exchange.md; later
builds take about a second per target.

``binary_info(path)`` reads a binary (ELF with pyelftools, PE with pefile,
Mach-O with macholib): format, architectures, imported libraries, exported
fmi2 symbols, the newest GLIBC symbol version it needs, minimum OS versions.
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

# x86_64-darwin and aarch64-darwin: one slice each (FMI 3.0 platform tuples, binaries/<tuple>/)
PLATFORMS = ("linux64", "win64", "darwin64", "x86_64-darwin", "aarch64-darwin", "host")
SUFFIX = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib", "x86_64-darwin": ".dylib",
          "aarch64-darwin": ".dylib", "host": ".so"}
ZIG_TARGETS = {"linux64": ("x86_64-linux-gnu.2.17",), "win64": ("x86_64-windows-gnu",),
               "darwin64": ("x86_64-macos.10.13", "aarch64-macos.11.0"),
               "x86_64-darwin": ("x86_64-macos.10.13",), "aarch64-darwin": ("aarch64-macos.11.0",)}
DARWIN = ("darwin64", "x86_64-darwin", "aarch64-darwin")
COMMON_FLAGS = ("-std=c99", "-pedantic", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden",
                "-g0")
GLIBC_BASELINE = (2, 17)

# Every FMI 2.0 co-simulation function (fmi2Functions.h); a CS FMU exports all of them.
FMI2_CS_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus")
# The functions FMI 2.0 Model Exchange adds (fmi2Functions.h); the native FMUs export both sets.
FMI2_ME_FUNCTIONS = (
    "fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode", "fmi2CompletedIntegratorStep",
    "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2GetEventIndicators",
    "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates")


class ToolchainError(RuntimeError):
    """A compiler is missing or a compilation failed (the message carries the compiler's diagnostics)."""


def zig_command() -> list[str]:
    """``python -m ziglang`` of the running interpreter (the ``ziglang`` package)."""
    import importlib.util
    if importlib.util.find_spec("ziglang") is None:
        raise ToolchainError("the 'ziglang' package is needed to cross-compile (pip install ziglang)")
    return [sys.executable, "-m", "ziglang"]


def fingerprint() -> str:
    """What a binary built here depends on besides its sources: this module (targets, flags) and zig's version.

    ``mrcosim.build`` reuses a binary only when this and the sources are unchanged.
    """
    import hashlib
    from importlib.metadata import PackageNotFoundError, version
    try:
        zig = version("ziglang")
    except PackageNotFoundError:
        zig = "none"
    return hashlib.sha256(Path(__file__).read_bytes() + b"\0ziglang " + zig.encode()).hexdigest()


def host_cc() -> str:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise ToolchainError("no C compiler (cc or gcc) on this machine")
    return cc


def _run(cmd: list[str], cwd: Path) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if done.returncode != 0:
        diagnostics = (done.stderr or done.stdout).strip()
        raise ToolchainError(f"{Path(cmd[0]).name} {' '.join(cmd[1:4])} ... failed (exit {done.returncode}):\n"
                             f"{diagnostics}")


def _flags(sources: list[Path], include_dirs: list[Path], defines: dict, build_dir: Path) -> list[str]:
    folders = {build_dir.resolve(), *(s.parent for s in sources), *include_dirs}
    # longest first, so a nested folder is mapped before the folder holding it
    maps = [f"-ffile-prefix-map={d}=." for d in sorted(map(str, folders), key=len, reverse=True)]
    defs = []
    for key, value in sorted(defines.items()):
        defs.append(f"-D{key}" if value is None else f"-D{key}={value}")
    return [*COMMON_FLAGS, *maps, *(f"-I{d}" for d in include_dirs), *defs]


def _compile_one(cc: list[str], target: str | None, sources: list[Path], include_dirs: list[Path], defines: dict,
                 out: Path, build_dir: Path, platform: str, shared: bool = True) -> None:
    cmd = list(cc)
    if target:
        cmd += ["-target", target]
    cmd += [*(["-shared"] if shared else []), *_flags(sources, include_dirs, defines, build_dir), "-s"]
    if platform in ("linux64", "host") and shared:
        cmd += ["-fPIC", "-Wl,-z,defs"]       # an unresolved symbol is a link error, not a load error
    if platform in DARWIN and shared:
        cmd += [f"-Wl,-install_name,{out.name}"]
    cmd += ["-o", str(out), *map(str, sources)]
    if platform in ("linux64", "host"):
        cmd += ["-lm", *([] if shared else ["-ldl"])]
    _run(cmd, cwd=build_dir)


def compile_shared(sources, out, platform: str, *, include_dirs=(), defines: dict | None = None) -> Path:
    """Compile C99 ``sources`` into the shared library ``out`` for ``platform`` (see PLATFORMS); returns ``out``.

    ``defines``: name -> value (None for a bare ``-Dname``); values are passed as given (quote C strings
    yourself). The result replaces ``out`` atomically. Raises ToolchainError with the compiler's message.
    """
    if platform not in PLATFORMS:
        raise ToolchainError(f"unknown platform '{platform}'; known: {', '.join(PLATFORMS)}")
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(d).resolve() for d in include_dirs]
    missing = [str(s) for s in sources if not s.is_file()]
    if missing:
        raise ToolchainError(f"C sources not found: {', '.join(missing)}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    defines = dict(defines or {})
    with tempfile.TemporaryDirectory(prefix="mrcosim-cc-") as tmp:
        build = Path(tmp)
        if platform == "host":
            _compile_one([host_cc()], None, sources, include_dirs, defines, build / out.name, build, platform)
            result = (build / out.name).read_bytes()
        elif platform == "darwin64":
            slices = []
            for target in ZIG_TARGETS[platform]:
                slice_dir = build / target
                slice_dir.mkdir()
                _compile_one([*zig_command(), "cc"], target, sources, include_dirs, defines, slice_dir / out.name,
                             slice_dir, platform)
                slices.append((slice_dir / out.name).read_bytes())
            result = write_fat_macho(slices)
        else:
            target, = ZIG_TARGETS[platform]
            _compile_one([*zig_command(), "cc"], target, sources, include_dirs, defines, build / out.name, build,
                         platform)
            result = (build / out.name).read_bytes()   # the win64 import library (.lib) stays behind
        part = out.with_name(out.name + ".part")
        part.write_bytes(result)
        os.chmod(part, 0o755)
        part.replace(out)
    return out


def compile_executable(sources, out, platform: str, *, include_dirs=(), defines: dict | None = None) -> Path:
    """A command-line program for ``platform`` ("linux64", "win64" or "host"; same flags as the libraries),
    e.g. native/fmu_script_host.c for Windows, run under wine by tools/wine_test.py."""
    if platform not in ("linux64", "win64", "host"):
        raise ToolchainError(f"no executables for platform '{platform}' here (linux64, win64, host)")
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(d).resolve() for d in include_dirs]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mrcosim-cc-") as tmp:
        build = Path(tmp)
        cc = [host_cc()] if platform == "host" else [*zig_command(), "cc"]
        target = None if platform == "host" else ZIG_TARGETS[platform][0]
        _compile_one(cc, target, sources, include_dirs, dict(defines or {}), build / out.name, build, platform,
                     shared=False)
        part = out.with_name(out.name + ".part")
        part.write_bytes((build / out.name).read_bytes())
        os.chmod(part, 0o755)
        part.replace(out)
    return out


def compile_library(sources, include_dirs, platform: str, output, defines: dict | None = None) -> Path:
    """The signature ``mrcosim.build`` calls (native/fmi2/README.md): ``compile_shared`` in another order."""
    return compile_shared(sources, output, platform, include_dirs=include_dirs, defines=defines)


# Mach-O universal ("fat") file: <mach-o/fat.h>. Everything big-endian.
FAT_MAGIC = 0xCAFEBABE
MH_MAGIC_64 = 0xFEEDFACF
CPU_TYPE_X86_64 = 0x01000007
CPU_TYPE_ARM64 = 0x0100000C
FAT_ALIGN = 14   # slices start on 2^14 = 16 KiB boundaries (the arm64 page size), as lipo writes them


def write_fat_macho(slices: list[bytes]) -> bytes:
    """One universal Mach-O from thin 64-bit Mach-O files (cputype/subtype read from each slice's header).

    Layout: fat_header {magic, nfat_arch}, then one fat_arch {cputype, cpusubtype, offset, size,
    align} per slice, then each slice at the next multiple of 2^FAT_ALIGN, zero padded.
    """
    archs = []
    for data in slices:
        magic, cputype, cpusubtype = struct.unpack_from("<III", data)
        if magic != MH_MAGIC_64:
            raise ToolchainError("a darwin slice is not a little-endian 64-bit Mach-O file")
        archs.append((cputype, cpusubtype & 0x00FFFFFF, data))
    if len({a[0] for a in archs}) != len(archs):
        raise ToolchainError("two darwin slices have the same CPU type")
    align = 1 << FAT_ALIGN
    offset = 8 + 20 * len(archs)
    header = struct.pack(">II", FAT_MAGIC, len(archs))
    body = b""
    for cputype, cpusubtype, data in archs:
        offset = -(-offset // align) * align
        header += struct.pack(">iiIII", cputype, cpusubtype, offset, len(data), FAT_ALIGN)
        offset += len(data)
    for _, _, data in archs:
        start = -(-(len(header) + len(body)) // align) * align
        body += b"\0" * (start - len(header) - len(body)) + data
    return header + body


@dataclass
class BinaryInfo:
    """What a host's loader sees of a shared library."""
    format: str                      # "ELF", "PE32+" (or "PE32"), "Mach-O"
    architectures: list[str]         # "x86_64", "arm64"
    imports: list[str]               # libraries the loader must find (DT_NEEDED, PE import DLLs, LC_LOAD_DYLIB)
    exports: list[str]               # exported fmi2* symbols (without Mach-O's leading underscore)
    is_shared_library: bool = True
    universal: bool = False          # Mach-O fat file
    glibc_max: tuple[int, ...] | None = None   # ELF: newest GLIBC_x.y symbol version referenced
    min_os: dict[str, str] = field(default_factory=dict)   # architecture -> minimum macOS / Windows version
    other_exports: list[str] = field(default_factory=list)  # exported symbols that are not fmi2* (should be none)


# Symbols the Mach-O linker defines in every dylib (the image header, the C++ ABI's DSO handle).
MACHO_LINKER_SYMBOLS = frozenset({"_mh_dylib_header", "__dso_handle"})


def binary_info(path) -> BinaryInfo:
    """Read an ELF, PE or Mach-O (thin or universal) shared library; raises ToolchainError for anything else."""
    path = Path(path)
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic == b"\x7fELF":
        return _elf_info(path)
    if magic[:2] == b"MZ":
        return _pe_info(path)
    if magic in (b"\xca\xfe\xba\xbe", b"\xcf\xfa\xed\xfe", b"\xce\xfa\xed\xfe"):
        return _macho_info(path)
    raise ToolchainError(f"{path.name}: not an ELF, PE or Mach-O file")


_ELF_ARCH = {"EM_X86_64": "x86_64", "EM_AARCH64": "arm64", "EM_386": "x86"}


def _elf_info(path: Path) -> BinaryInfo:
    from elftools.elf.dynamic import DynamicSection
    from elftools.elf.elffile import ELFFile
    from elftools.elf.gnuversions import GNUVerNeedSection
    with open(path, "rb") as f:
        elf = ELFFile(f)
        needed, exports, glibc = [], [], []
        for section in elf.iter_sections():
            if isinstance(section, DynamicSection):
                needed += [t.needed for t in section.iter_tags() if t.entry.d_tag == "DT_NEEDED"]
            elif isinstance(section, GNUVerNeedSection):
                for _, auxiliaries in section.iter_versions():
                    for aux in auxiliaries:
                        if aux.name.startswith("GLIBC_") and aux.name[6:].replace(".", "").isdigit():
                            glibc.append(tuple(int(p) for p in aux.name[6:].split(".")))
        dynsym = elf.get_section_by_name(".dynsym")
        for sym in (dynsym.iter_symbols() if dynsym else ()):
            if (sym["st_shndx"] != "SHN_UNDEF" and sym["st_info"]["bind"] in ("STB_GLOBAL", "STB_WEAK")
                    and sym["st_other"]["visibility"] in ("STV_DEFAULT", "STV_PROTECTED")):
                exports.append(sym.name)
        return BinaryInfo("ELF", [_ELF_ARCH.get(elf["e_machine"], elf["e_machine"])], needed,
                          sorted(s for s in exports if s.startswith("fmi2")), elf["e_type"] == "ET_DYN",
                          glibc_max=max(glibc) if glibc else None,
                          other_exports=sorted(s for s in exports if not s.startswith("fmi2")))


def _pe_info(path: Path) -> BinaryInfo:
    import pefile
    pe = pefile.PE(str(path), fast_load=True)
    try:
        pe.parse_data_directories(directories=[pefile.DIRECTORY_ENTRY["IMAGE_DIRECTORY_ENTRY_IMPORT"],
                                               pefile.DIRECTORY_ENTRY["IMAGE_DIRECTORY_ENTRY_EXPORT"]])
        machine = {0x8664: "x86_64", 0x14C: "x86", 0xAA64: "arm64"}.get(pe.FILE_HEADER.Machine,
                                                                        hex(pe.FILE_HEADER.Machine))
        fmt = "PE32+" if pe.OPTIONAL_HEADER.Magic == 0x20B else "PE32"
        imports = [e.dll.decode() for e in getattr(pe, "DIRECTORY_ENTRY_IMPORT", [])]
        exports = [s.name.decode() for s in getattr(getattr(pe, "DIRECTORY_ENTRY_EXPORT", None), "symbols", [])
                   if s.name]
        opt = pe.OPTIONAL_HEADER
        return BinaryInfo(fmt, [machine], imports, sorted(e for e in exports if e.startswith("fmi2")), pe.is_dll(),
                          min_os={machine: f"Windows {opt.MajorOperatingSystemVersion}.{opt.MinorOperatingSystemVersion}"},
                          other_exports=sorted(e for e in exports if not e.startswith("fmi2")))
    finally:
        pe.close()


def _macho_info(path: Path) -> BinaryInfo:
    from macholib import mach_o
    from macholib.MachO import MachO
    from macholib.SymbolTable import SymbolTable
    archs, imports, exports, others, min_os = [], [], None, set(), {}
    macho = MachO(str(path))
    for header in macho.headers:
        arch = {CPU_TYPE_X86_64: "x86_64", CPU_TYPE_ARM64: "arm64"}.get(header.header.cputype,
                                                                        hex(header.header.cputype))
        archs.append(arch)
        if header.header.filetype != mach_o.MH_DYLIB:
            raise ToolchainError(f"{path.name} ({arch}): not a dylib (Mach-O filetype {header.header.filetype})")
        for lc, cmd, data in header.commands:
            if lc.cmd in (mach_o.LC_LOAD_DYLIB, mach_o.LC_LOAD_WEAK_DYLIB, mach_o.LC_REEXPORT_DYLIB):
                name = data.rstrip(b"\0").decode()
                if name not in imports:
                    imports.append(name)
            elif lc.cmd == mach_o.LC_BUILD_VERSION:
                min_os[arch] = f"{cmd.minos >> 16}.{(cmd.minos >> 8) & 0xFF}"
            elif lc.cmd == mach_o.LC_VERSION_MIN_MACOSX:
                min_os[arch] = f"{cmd.version >> 16}.{(cmd.version >> 8) & 0xFF}"
        table = SymbolTable(macho, header)
        # external (N_EXT) and defined in a section (N_SECT): what the dylib exports
        names = {name.decode()[1:] for nlist, name in table.nlists   # C names carry a leading '_'
                 if nlist.n_type & mach_o.N_EXT and nlist.n_type & mach_o.N_TYPE == mach_o.N_SECT}
        fmi = {n for n in names if n.startswith("fmi2")}
        others |= names - fmi - MACHO_LINKER_SYMBOLS
        exports = fmi if exports is None else exports & fmi   # what every slice exports
    with open(path, "rb") as f:
        universal = f.read(4) == b"\xca\xfe\xba\xbe"
    return BinaryInfo("Mach-O", archs, imports, sorted(exports or ()), True, universal=universal, min_os=min_os,
                      other_exports=sorted(others))
