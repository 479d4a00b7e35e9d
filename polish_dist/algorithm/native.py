"""The search's C kernel (``_native.c``), when the install could build it.

The kernel steps a node's K children and walks the tree in C, with results bit-identical to the
Python loops it replaces (``tests/test_native.py``); without a C compiler at install time the
search keeps its Python loops. ``POLISH_DIST_NATIVE=0`` turns the kernel off in a process (to
compare the two: ``polish-dist bench search --python``).

The kernel calls MuJoCo through pointers to the functions of the very libmujoco the ``mujoco``
package has loaded, so it needs no MuJoCo headers and can't pair one MuJoCo's mjData with
another's functions.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os

import mujoco

try:
    from polish_dist.algorithm import _native
except ImportError:  # not built (no compiler when installed): the Python loops run instead
    _native = None

MUJOCO_FUNCTIONS = ("mj_setState", "mj_getState", "mj_step", "mj_rnePostConstraint")


def enabled() -> bool:
    """Whether this process uses the kernel: built, and not turned off by POLISH_DIST_NATIVE=0."""
    return _native is not None and os.environ.get("POLISH_DIST_NATIVE", "1") != "0" \
        and _mujoco_functions() is not None


def kernel():
    return _native


def _loaded_libmujoco() -> str | None:
    """The path of the libmujoco this process mapped when it imported ``mujoco``."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.split(maxsplit=5)[-1].strip()
                if os.path.basename(path).startswith("libmujoco"):
                    return path
    except OSError:  # no /proc (macOS): the library named after the package's version
        pass
    here = os.path.dirname(mujoco.__file__)
    matches = glob.glob(os.path.join(here, f"libmujoco*{mujoco.__version__}*"))
    return matches[0] if len(matches) == 1 else None


@functools.cache
def _mujoco_functions() -> tuple[int, ...] | None:
    path = _loaded_libmujoco()
    if path is None:
        return None
    lib = ctypes.CDLL(path)  # the same handle as the one mujoco's bindings use
    return tuple(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
                 for name in MUJOCO_FUNCTIONS)


def address(array) -> int:
    return array.ctypes.data


def make_stepper(model, data, frame_skip: int, spec: int, contact_forces: bool):
    """The kernel's handle on one env's model and data (valid while both live)."""
    set_state, get_state, step, rne = _mujoco_functions()
    return _native.make_stepper(
        set_state, get_state, step, rne if contact_forces else None,
        model._address, data._address, address(data.ctrl), address(data.xpos),
        address(data.xipos), address(data.cfrc_ext), model.nu, model.nbody,
        mujoco.mj_stateSize(model, spec), frame_skip, int(spec))
