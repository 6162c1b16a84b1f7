"""fmpy's FMU classes with their function table built once per class, not once per instance.

fmpy's ``_FMU._loadFunctions`` runs ``inspect.getmembers`` and ``inspect.signature`` over some 34
FMI methods of the class for every instance it makes, to learn each C function's argument names,
argument types and result type: 2-4 ms per instance, eight instances per 10 s run (range check and
run), about a quarter of ``run()``'s own CPU (issue 17). Those three facts come from the class's
annotations only, so ``fast(cls)`` learns them from fmpy's own ``_loadFunctions`` on the first instance
and gives every later instance the same table, with the functions looked up in its own library.
tests/test_unpacked.py compares the tables with fmpy's.
"""
from __future__ import annotations

import threading

_CLASSES: dict[type, type] = {}
_LOCK = threading.Lock()


def fast(cls: type) -> type:
    """A subclass of the fmpy FMU class ``cls`` (FMU2Slave, FMU3Slave) that loads its functions from a
    per-class table after the first instance."""
    with _LOCK:
        sub = _CLASSES.get(cls)
        if sub is None:
            sub = type(cls.__name__, (cls,), {"_loadFunctions": _load, "_table": None,
                                              "__module__": __name__})
            _CLASSES[cls] = sub
    return sub


def _load(self) -> None:
    table = type(self)._table
    if table is None:   # fmpy's own way, once; then what it found
        super(type(self), self)._loadFunctions()
        type(self)._table = [(name, f.argnames, f.argtypes, f.restype) for name, f in self._functions.items()]
        return
    for name, argnames, argtypes, restype in table:
        c_fun = getattr(self.dll, name)
        c_fun.argnames = argnames
        c_fun.argtypes = argtypes
        c_fun.restype = restype
        self._functions[name] = c_fun
