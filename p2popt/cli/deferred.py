"""Deferred imports of third-party modules the commands never use but their libraries import eagerly.

``import trimesh`` imports SciPy's array-API layer, which clones NumPy's namespace (``dir(numpy)`` and
``hasattr`` on every name) and so imports ``numpy.f2py`` (with ``charset_normalizer``) and
``numpy.testing``; trimesh's voxel module imports ``scipy.ndimage``. No command calls any of them.
:func:`defer` puts a stand-in module in ``sys.modules`` (and on its parent package) for each such
name: importing it gives the stand-in, and the first attribute asked of it imports the real module
(which then replaces the stand-in in ``sys.modules`` and on the parent) and answers from it, so code
that does use the module gets the real one, only later. The command line does this for its own
process (:func:`p2popt.cli.base.main`); library users importing p2popt are not affected.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Iterable

#: Imported by the solve and batch paths' libraries at their import, used by none of the commands:
#: also ``scipy.spatial.transform`` (rotations, ~0.1 CPU s: ``scipy.spatial`` imports it; trimesh and
#: p2popt use its hulls and trees only) and ``scipy.linalg._decomp_interpolative`` (which imports
#: ``scipy.fft``; SciPy's linear programming imports it for a redundancy removal that the commands'
#: LPs, on HiGHS, never run).
DEFERRED = ("numpy.f2py", "numpy.testing", "scipy.ndimage", "scipy.spatial.transform",
            "scipy.linalg._decomp_interpolative")

#: Of :data:`DEFERRED`, the submodules their own parent package imports at its import: they are
#: looked up without importing the parent (which would import them for real); the parent's import
#: then binds the stand-in (``from . import transform`` finds it in ``sys.modules``). The others'
#: parents are imported for the lookup, as :func:`importlib.util.find_spec` does.
IMPORTED_BY_THEIR_PARENT = frozenset({"scipy.spatial.transform", "scipy.linalg._decomp_interpolative"})


class DeferredModule(types.ModuleType):
    """A stand-in for a module not imported yet; any attribute it does not have imports the real one."""

    def __getattr__(self, attr: str):
        return getattr(self._deferred_load(), attr)

    def _deferred_load(self) -> types.ModuleType:
        """The real module, imported on the first call (the stand-in leaves ``sys.modules`` first)."""
        state = object.__getattribute__(self, "__dict__")
        real = state.get("_deferred_real")
        if real is None:
            name = state["__name__"]
            if sys.modules.get(name) is self:
                del sys.modules[name]
            real = importlib.import_module(name)  # which also sets it on its parent package
            state["_deferred_real"] = real
        return real


def _find_spec(name: str, import_parent: bool = True):
    """The import spec of module ``name`` (``None`` when it is not installed); with ``import_parent``
    false and the parent package not imported yet, found without importing the parent: the parent's
    own spec gives the folders to look in.
    """
    parent = name.rpartition(".")[0]
    try:
        if import_parent or not parent or parent in sys.modules:
            return importlib.util.find_spec(name)
        parent_spec = _find_spec(parent, import_parent=False)
        if parent_spec is None or parent_spec.submodule_search_locations is None:
            return None
        return importlib.machinery.PathFinder.find_spec(name, list(parent_spec.submodule_search_locations))
    except (ImportError, ValueError):
        return None


def defer(names: Iterable[str] = DEFERRED) -> list[str]:
    """Put a :class:`DeferredModule` in ``sys.modules`` for each of ``names`` not imported yet and
    installed (its parent package is imported first, unless it is one of
    :data:`IMPORTED_BY_THEIR_PARENT`); returns the names deferred.
    """
    done = []
    for name in names:
        if name in sys.modules:
            continue
        spec = _find_spec(name, import_parent=name not in IMPORTED_BY_THEIR_PARENT)
        if spec is None:
            continue
        module = DeferredModule(name)
        module.__spec__ = spec  # what the import system reads of a module already in sys.modules
        module.__loader__ = spec.loader
        if spec.submodule_search_locations is not None:
            # a package's own path: importing one of its submodules then does not import the package
            # (the import system asks for the path between its check for the submodule and its load)
            module.__path__ = list(spec.submodule_search_locations)
            module.__package__ = name
        else:
            module.__package__ = name.rpartition(".")[0]
        sys.modules[name] = module
        parent, _, child = name.rpartition(".")
        if parent in sys.modules:
            # `import numpy.f2py as f2py` and `from scipy import ndimage` read the parent's attribute
            # (a parent imported later gets it from its own `from . import child`, which finds the
            # stand-in in sys.modules)
            setattr(sys.modules[parent], child, module)
        done.append(name)
    return done


#: The SciPy releases (exact versions) whose import-time docstring decorators :class:`UnrenderedDoc` was
#: checked against: any other release renders its notes as usual (a later release may ask more of
#: ``FunctionDoc`` than this stand-in answers).
SCIPY_DOC_VERSIONS = ("1.17.1",)


class UnrenderedDoc:
    """What SciPy's import-time decorators ask of numpydoc's ``FunctionDoc``, without its parse: the
    sections are empty lists and the text is the function's docstring as written.

    ``scipy._lib._array_api.xp_capabilities`` (and the keyword-deprecation and ``rng`` decorators of
    ``scipy._lib``) parse the docstring of each function they decorate at SciPy's import (~280 in the
    quickstart's modules, ~0.2 CPU s), append a note (the array-API support table, a deprecation
    admonition) to a section and write the docstring back: with this class the docstring stays as
    written (no note). Only ``__doc__`` texts change; no code reads them.
    """

    def __init__(self, func=None, *args, **kwargs) -> None:  # noqa: ANN001 - FunctionDoc's signature
        doc = kwargs.get("doc", args[1] if len(args) > 1 else None)
        self._text = (doc if doc is not None else getattr(func, "__doc__", None)) or ""
        self._sections: dict[str, list] = {}

    def __getitem__(self, key: str) -> list:
        return self._sections.setdefault(key, [])

    def __setitem__(self, key: str, value) -> None:  # noqa: ANN001
        self._sections[key] = value

    def __str__(self) -> str:
        return "\n" + self._text  # the callers drop the first line (FunctionDoc's signature line)


def skip_scipy_doc_notes() -> bool:
    """Make SciPy's import-time docstring decorators cheap (:class:`UnrenderedDoc` for
    ``scipy._lib._docscrape.FunctionDoc``), when SciPy's array-API layer is not imported yet and SciPy is
    a version this was checked against (:data:`SCIPY_DOC_VERSIONS`); returns whether it did. Imports
    ``scipy`` and ``scipy._lib._docscrape`` (pure Python, a few ms).
    """
    if "scipy._lib._array_api" in sys.modules or importlib.util.find_spec("scipy") is None:
        return False
    import scipy

    if scipy.__version__ not in SCIPY_DOC_VERSIONS:
        return False
    from scipy._lib import _docscrape

    if not isinstance(getattr(_docscrape, "FunctionDoc", None), type):
        return False
    _docscrape.FunctionDoc = UnrenderedDoc
    return True


def is_loaded(name: str) -> bool:
    """Whether module ``name`` is imported for real (not absent, not a stand-in still deferred)."""
    module = sys.modules.get(name)
    if module is None:
        return False
    if isinstance(module, DeferredModule):
        return object.__getattribute__(module, "__dict__").get("_deferred_real") is not None
    return True


__all__ = [
    "DEFERRED", "IMPORTED_BY_THEIR_PARENT", "SCIPY_DOC_VERSIONS", "DeferredModule", "UnrenderedDoc", "defer",
    "is_loaded", "skip_scipy_doc_notes",
]
