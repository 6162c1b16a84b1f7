"""Test-only build of the native physics (src/mrcosim/native/physics) as one host shared library.

No FMI: the C physics is called through ctypes with a malloc-backed MrcAllocator that counts
live blocks, so a test can also assert that nothing leaks. Compiled as the FMU build compiles it:
no -D defines, so the bounds are support.h's (``harness_limits`` reads them; each model.c checks
them against the generated MC_LIMIT_* at compile time). MRCOSIM_SANITIZE=1 in the environment
builds with ASan+UBSan.
"""
from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

PHYSICS = Path(__file__).resolve().parents[1] / "src" / "mrcosim" / "native" / "physics"
SOURCES = ("support.c", "rng.c", "road.c", "vehicle.c")
FLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-std=c99",
         "-pedantic")

HARNESS = r"""
#include <stddef.h>
#include <stdlib.h>
#include "support.h"
#include "road.h"

static long live_blocks;   /* test harness only: one process, one test at a time */

static void *test_allocate(void *context, size_t count, size_t size)
{
    void *p = calloc(count, size);
    (void)context;
    if (p != NULL)
        live_blocks++;
    return p;
}

static void test_release(void *context, void *pointer)
{
    (void)context;
    live_blocks--;
    free(pointer);
}

void harness_allocator(MrcAllocator *a)
{
    a->allocate = test_allocate;
    a->release = test_release;
    a->context = NULL;
}

long harness_live_blocks(void) { return live_blocks; }
size_t harness_road_size(void) { return sizeof(MrcRoad); }
size_t harness_rng_size(void) { return sizeof(MrcRandom); }
size_t harness_road_rng_offset(void) { return offsetof(MrcRoad, rng); }
void harness_limits(long long out[4])
{
    out[0] = MAX_SUBSTEPS_PER_STEP;
    out[1] = ROAD_MAX_POINTS;
    out[2] = CSV_MAX_BYTES;
    out[3] = CSV_MAX_LINE;
}
"""


class RoadParameters(ctypes.Structure):
    """MrcRoadParameters of road.h."""
    _fields_ = [("profile", ctypes.c_char_p), ("roughness_class", ctypes.c_char_p),
                ("speed", ctypes.c_double), ("start_distance", ctypes.c_double),
                ("seed", ctypes.c_int64), ("iso_spatial_step", ctypes.c_double),
                ("iso_cutoff", ctypes.c_double), ("sines_count", ctypes.c_int64),
                ("sines_n_min", ctypes.c_double), ("sines_n_max", ctypes.c_double),
                ("bump_height", ctypes.c_double), ("bump_length", ctypes.c_double),
                ("bump_position", ctypes.c_double), ("sine_amplitude", ctypes.c_double),
                ("sine_wavelength", ctypes.c_double), ("csv_file", ctypes.c_char_p)]


class VehicleParameters(ctypes.Structure):
    """MrcVehicleParameters of vehicle.h."""
    _fields_ = [(name, ctypes.c_double) for name in ("ms", "mu", "ks", "kt", "max_internal_step")]


class Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("release", ctypes.c_void_p), ("context", ctypes.c_void_p)]


def compile_library(out_dir: Path) -> ctypes.CDLL:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc) on this machine")
    harness = out_dir / "harness.c"
    harness.write_text(HARNESS)
    lib = out_dir / "libphysics.so"
    # MRCOSIM_SANITIZE=1: build with ASan+UBSan (run pytest with the ASan runtime in LD_PRELOAD)
    sanitize = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"] \
        if os.environ.get("MRCOSIM_SANITIZE") == "1" else []
    cmd = [cc, *FLAGS, *sanitize, "-I", str(PHYSICS), "-o", str(lib),
           *(str(PHYSICS / s) for s in SOURCES), str(harness), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return declare(ctypes.CDLL(str(lib)))


def declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    c_double_p = ctypes.POINTER(ctypes.c_double)
    sigs = {
        "mrc_random_seed": (None, [ctypes.c_void_p, ctypes.c_int64]),
        "mrc_random_uint32": (ctypes.c_uint32, [ctypes.c_void_p]),
        "mrc_random_random": (ctypes.c_double, [ctypes.c_void_p]),
        "mrc_random_uniform": (ctypes.c_double, [ctypes.c_void_p, ctypes.c_double, ctypes.c_double]),
        "mrc_random_gauss": (ctypes.c_double, [ctypes.c_void_p, ctypes.c_double, ctypes.c_double]),
        "mrc_repr_double": (None, [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_double]),
        "mrc_repr_string": (None, [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p]),
        "mrc_fsum": (ctypes.c_int, [c_double_p, ctypes.c_size_t, c_double_p]),
        "mrc_road_default_parameters": (None, [ctypes.POINTER(RoadParameters)]),
        "mrc_road_init": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(RoadParameters),
                                         ctypes.POINTER(Allocator), ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_free": (None, [ctypes.c_void_p]),
        "mrc_road_height": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_double, c_double_p,
                                           ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_slope": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_double, c_double_p,
                                          ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_distance": (ctypes.c_double, [ctypes.c_void_p, ctypes.c_double]),
        "mrc_road_host_time": (ctypes.c_double, [ctypes.c_double]),
        "mrc_road_height_at": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_double, c_double_p,
                                              ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_velocity_at": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_double, c_double_p,
                                                ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_grid_heights": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_size_t, c_double_p,
                                                 ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_copy": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_serialized_size": (ctypes.c_size_t, [ctypes.c_void_p]),
        "mrc_road_serialize": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_road_deserialize": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t,
                                                ctypes.POINTER(Allocator), ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_vehicle_check_parameters": (ctypes.c_int, [ctypes.POINTER(VehicleParameters),
                                                        ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_vehicle_substeps": (ctypes.c_long, [ctypes.POINTER(VehicleParameters), ctypes.c_double,
                                                 ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_vehicle_step": (ctypes.c_int, [c_double_p, ctypes.POINTER(VehicleParameters), ctypes.c_double,
                                            ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double,
                                            ctypes.c_char_p, ctypes.c_size_t]),
        "mrc_vehicle_outputs": (None, [c_double_p, ctypes.POINTER(VehicleParameters), ctypes.c_double,
                                       ctypes.c_double, c_double_p]),
        "harness_allocator": (None, [ctypes.POINTER(Allocator)]),
        "harness_live_blocks": (ctypes.c_long, []),
        "harness_road_size": (ctypes.c_size_t, []),
        "harness_rng_size": (ctypes.c_size_t, []),
        "harness_road_rng_offset": (ctypes.c_size_t, []),
        "harness_limits": (None, [ctypes.POINTER(ctypes.c_longlong)]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes
    return lib


def relative_difference(a: float, b: float) -> float:
    """|a - b| / max(|a|, |b|), 0 for equal values (both zero included)."""
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b))
