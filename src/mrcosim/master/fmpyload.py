"""What fmpy does per FMU instance or per file, done once: function tables per class, model descriptions
per content.

fmpy's ``_FMU._loadFunctions`` runs ``inspect.getmembers`` and ``inspect.signature`` over some 34
FMI methods of the class for every instance it makes, to learn each C function's argument names,
argument types and result type: 2-4 ms per instance, eight instances per 10 s run (range check and
run), about a quarter of ``run()``'s own CPU (issue 17). Those three facts come from the class's
annotations only, so ``fast(cls)`` learns them from fmpy's own ``_loadFunctions`` on the first instance
and gives every later instance the same table, with the functions looked up in its own library.
tests/test_unpacked.py compares the tables with fmpy's.

``model_description(path)``: fmpy's ``read_model_description`` (with its schema validation) of an FMU
archive, parsed once per content per process. It cost 3.3 ms per FMU, for every FMU of every run
(paper-table4's 15 runs: 60 parses). The key is the SHA-256 of the archive's bytes, read at every call
(0.2 ms for ours), and the description is parsed from the very bytes hashed, so an archive changed in
place is parsed again and never answered from another content's entry. A folder (an FMU the user
unpacked) or an XML file is read every time. The description is shared, read-only, by every Slave of
those bytes: nothing in the master writes to it.
"""
from __future__ import annotations

import hashlib
import io
import os
import threading

_CLASSES: dict[type, type] = {}
_LOCK = threading.Lock()
_DESCRIPTIONS: dict[str, object] = {}   # SHA-256 of an archive -> its parsed model description
MAX_DESCRIPTIONS = 64                    # a sweep over many FMUs keeps the newest ones


def model_description(path: str):
    """fmpy's ``read_model_description(path)``, from this process's cache for an archive of the same bytes
    (module docstring); raises what fmpy raises."""
    from fmpy import read_model_description
    if os.path.isdir(path) or str(path).lower().endswith(".xml"):   # fmpy reads those as files, not archives
        return read_model_description(path)
    with open(path, "rb") as f:
        data = f.read()
    digest = hashlib.sha256(data).hexdigest()
    with _LOCK:
        md = _DESCRIPTIONS.get(digest)
    if md is None:
        md = read_model_description(io.BytesIO(data))   # the bytes hashed, whatever the file holds by now
        with _LOCK:
            _DESCRIPTIONS[digest] = md
            while len(_DESCRIPTIONS) > MAX_DESCRIPTIONS:
                del _DESCRIPTIONS[next(iter(_DESCRIPTIONS))]
    return md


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
