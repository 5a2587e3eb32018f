"""Deferred imports of third-party modules the commands never use but their libraries import eagerly.

``import trimesh`` imports SciPy's array-API layer, which clones NumPy's namespace (``dir(numpy)`` and
``hasattr`` on every name) and so imports ``numpy.f2py`` (with ``charset_normalizer``) and
``numpy.testing``; trimesh's voxel module imports ``scipy.ndimage``. No command calls any of them.
:func:`defer` puts a stand-in module in ``sys.modules`` (and on its parent package) for each such
name: importing it gives the stand-in, and the first attribute asked of it imports the real module
(which then replaces the stand-in in ``sys.modules`` and on the parent) and answers from it, so code
that does use the module gets the real one, only later. The command line does this for its own
process (:func:`p2popt.cli.base.main`); library users importing p2popt are not affected.

Some modules bind a name of a deferred module at their import and use it as an annotation only
(trimesh's ``base`` does ``from networkx import Graph`` and ``from rtree.index import Index``, which would
import the whole of networkx, ~0.2 CPU s, and rtree, whose library search runs ``ldconfig`` and a
compiler in subprocesses): :data:`LENT_NAMES` lists them, and while that module is imported (only) the
stand-in answers those names with a :class:`DeferredName`, which the real name replaces in the module
once the real module is imported (any use of the placeholder imports it).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Iterable

#: Imported by the solve and batch paths' libraries at their import, used by none of the commands:
#: also ``scipy.spatial.transform`` (rotations, ~0.1 CPU s: ``scipy.spatial`` imports it; trimesh and
#: p2popt use its hulls and k-d trees only), ``scipy.linalg._decomp_interpolative`` (which imports
#: ``scipy.fft``; SciPy's linear programming imports it for a redundancy removal that the commands'
#: LPs, on HiGHS, never run), Pillow's ``Image``, ``ImageChops`` and ``ImageDraw`` (trimesh binds them at
#: its import for textures and 2-D rasters; ``ImageDraw`` reads ``Image.core`` at its own import: ~0.04
#: CPU s), ``lxml.etree`` (trimesh's SVG and URDF readers bind it: ~0.01 CPU s), ``numpy.polynomial``
#: (SciPy's clone of NumPy's namespace asks for it: ~0.005 CPU s), networkx (~0.2 CPU s) and rtree (its
#: library search runs ``ldconfig`` and a compiler in subprocesses, ~0.1 s), whose names trimesh's
#: ``base`` binds (:data:`LENT_NAMES`), and ``scipy.optimize``'s package (~0.1 CPU s with
#: ``scipy.sparse.linalg``: trimesh's ``nsphere`` binds ``leastsq``; p2popt imports the submodules it
#: uses, ``_nnls`` and ``_highspy``), ``scipy.special`` (~0.05 CPU s: ``scipy.spatial.distance`` binds
#: ``rel_entr``). trimesh uses networkx to repair a mesh's face winding and rtree
#: for point containment and nearest faces: where a command asks that of a mesh, the module is
#: imported then.
DEFERRED = ("numpy.f2py", "numpy.testing", "scipy.ndimage", "scipy.spatial.transform",
            "scipy.linalg._decomp_interpolative", "PIL.Image", "PIL.ImageChops", "PIL.ImageDraw", "lxml.etree",
            "numpy.polynomial", "networkx", "rtree", "rtree.index", "scipy.optimize", "scipy.special")

#: Of :data:`DEFERRED`, the submodules their own parent package imports at its import: they are
#: looked up without importing the parent (which would import them for real); the parent's import
#: then binds the stand-in (``from . import transform`` finds it in ``sys.modules``). The others'
#: parents are imported for the lookup, as :func:`importlib.util.find_spec` does.
IMPORTED_BY_THEIR_PARENT = frozenset({"scipy.spatial.transform", "scipy.linalg._decomp_interpolative",
                                      "rtree.index"})

#: Per importing module, the names it binds at its import from a deferred module (``{importer: {module:
#: names}}``) and uses only as annotations or by calling them in its functions: while the importer is
#: imported those names are lent (:class:`DeferredName`, whose call imports the module), where its
#: distribution is a version this was checked against (:data:`LENT_VERSIONS`; with any other its import
#: asks the stand-ins for the real names, which imports the modules as usual). trimesh 5.2.5's ``base``:
#: ``Graph`` annotates ``Trimesh.vertex_adjacency_graph``, ``Index`` ``triangles_tree`` and
#: ``face_adjacency_tree``; its ``nsphere``: ``fit_nsphere`` calls ``leastsq``. The other trimesh modules
#: bind the module itself (``import networkx as nx``) or import it in the functions that use it. SciPy
#: 1.17.1's ``scipy.spatial.distance``: ``jensenshannon`` calls ``rel_entr`` (``scipy.spatial`` imports the
#: module at its own import, and with it all of ``scipy.special``).
LENT_NAMES: dict[str, dict[str, tuple[str, ...]]] = {
    "trimesh.base": {"networkx": ("Graph",), "rtree.index": ("Index",)},
    "trimesh.nsphere": {"scipy.optimize": ("leastsq",)},
    "scipy.spatial.distance": {"scipy.special": ("rel_entr",)},
}

#: The distribution of each importer of :data:`LENT_NAMES` (by its top-level package) and its versions checked.
LENT_VERSIONS: dict[str, tuple[str, ...]] = {"trimesh": ("5.2.5",), "scipy": ("1.17.1",)}


class DeferredModule(types.ModuleType):
    """A stand-in for a module not imported yet; any attribute it does not have imports the real one,
    except: a package's submodule, which imports that submodule only (as ``from package import
    submodule`` does); while a module of :data:`LENT_NAMES` is imported, the names lent to it, which give
    a :class:`DeferredName`; ``__path__`` of a module that is no package (the import system's question).
    """

    def __getattr__(self, attr: str):
        state = object.__getattribute__(self, "__dict__")
        if state.get("_deferred_real") is None:
            if attr == "__path__":  # not a package (a package's stand-in has its path): as the real module
                raise AttributeError(attr)
            if attr in state.get("_deferred_lending", ()):
                lent = state.setdefault("_deferred_lent", {})
                if attr not in lent:
                    lent[attr] = DeferredName(self, attr)
                return lent[attr]
            if "__path__" in state and _find_spec(f"{state['__name__']}.{attr}", import_parent=False) is not None:
                # a submodule (`from . import core` in a submodule of the package): imported alone, as
                # `from package import submodule` imports it; its import binds it on this stand-in
                return importlib.import_module(f"{state['__name__']}.{attr}")
        return getattr(self._deferred_load(), attr)

    def _deferred_load(self) -> types.ModuleType:
        """The real module, imported on the first call (the stand-in leaves ``sys.modules`` first); the
        submodules imported before it are bound on it (as their own import binds them on a package
        already imported) and each lent name is replaced by the real one where it was bound.
        """
        state = object.__getattribute__(self, "__dict__")
        real = state.get("_deferred_real")
        if real is None:
            name = state["__name__"]
            if sys.modules.get(name) is self:
                del sys.modules[name]
            real = importlib.import_module(name)  # which also sets it on its parent package
            state["_deferred_real"] = real
            prefix = name + "."
            for sub, module in list(sys.modules.items()):
                child = sub[len(prefix):]
                if sub.startswith(prefix) and "." not in child and module is not None and child not in vars(real):
                    setattr(real, child, module)
            for holder, key, placeholder in state.pop("_deferred_bound", ()):
                if vars(holder).get(key) is placeholder:
                    setattr(holder, key, getattr(real, placeholder.attr))
        return real


class DeferredName:
    """A name of a deferred module (:class:`DeferredModule`) bound by a module of :data:`LENT_NAMES` at its
    import, before the real module is: calling it or asking it an attribute imports the real module and
    answers from the real name, which also replaces the placeholder in the module that bound it.
    (Annotations evaluated at that module's import keep the placeholder.)
    """

    def __init__(self, module: DeferredModule, attr: str) -> None:
        self.module = module
        self.attr = attr

    def resolve(self):  # noqa: ANN201 - whatever the real module holds under the name
        """The real name (imports the real module)."""
        return getattr(self.module._deferred_load(), self.attr)

    def __call__(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN204
        """The real name called."""
        return self.resolve()(*args, **kwargs)

    def __getattr__(self, attr: str):
        if attr.startswith("__") and attr.endswith("__"):  # copy, pickle and friends probing: not a use
            raise AttributeError(attr)
        return getattr(self.resolve(), attr)

    def __repr__(self) -> str:
        return f"<deferred name {object.__getattribute__(self.module, '__name__')}.{self.attr}>"


class _LendingLoader:
    """The loader of a module of :data:`LENT_NAMES`: runs the real loader's ``exec_module`` with the
    lent names answered by the stand-ins, then gives the module its real loader back and records, on
    each stand-in, where the module bound a placeholder (replaced when the real module is imported).
    """

    def __init__(self, loader, lent: dict[str, tuple[str, ...]]) -> None:  # noqa: ANN001 - an importlib loader
        self.loader = loader
        self.lent = lent

    def create_module(self, spec):  # noqa: ANN001, ANN201 - the import protocol's
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        stand_ins = {name: sys.modules.get(name) for name in self.lent}
        stand_ins = {name: m for name, m in stand_ins.items() if isinstance(m, DeferredModule) and not is_loaded(name)}
        for name, stand_in in stand_ins.items():
            object.__getattribute__(stand_in, "__dict__")["_deferred_lending"] = frozenset(self.lent[name])
        try:
            self.loader.exec_module(module)
        finally:
            for stand_in in stand_ins.values():
                object.__getattribute__(stand_in, "__dict__").pop("_deferred_lending", None)
            module.__loader__ = self.loader
            if module.__spec__ is not None:
                module.__spec__.loader = self.loader
        for stand_in in stand_ins.values():
            state = object.__getattribute__(stand_in, "__dict__")
            placeholders = {id(p) for p in state.get("_deferred_lent", {}).values()}
            state.setdefault("_deferred_bound", []).extend(
                (module, key, value) for key, value in vars(module).items() if id(value) in placeholders)


class _LendingFinder(importlib.abc.MetaPathFinder):
    """Finds the modules of :data:`LENT_NAMES` as the path finder does, with a :class:`_LendingLoader`
    where their distribution is a version of :data:`LENT_VERSIONS` (any other is found as usual, and its
    import then imports the modules it binds names of); leaves ``sys.meta_path`` once each has been found.
    """

    def __init__(self, lent: dict[str, dict[str, tuple[str, ...]]]) -> None:
        self.lent = dict(lent)

    def find_spec(self, fullname: str, path=None, target=None):  # noqa: ANN001, ANN201 - the import protocol's
        """The spec of ``fullname`` if it is one of the importers (else ``None``: the next finders')."""
        if fullname not in self.lent:
            return None
        lent = self.lent.pop(fullname)
        if not self.lent and self in sys.meta_path:
            sys.meta_path.remove(self)
        if not _checked_version(fullname.partition(".")[0]):
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _LendingLoader(spec.loader, lent)
        return spec


def _checked_version(distribution: str) -> bool:
    """Whether ``distribution`` is installed in a version of :data:`LENT_VERSIONS`."""
    from importlib import metadata

    try:
        return metadata.version(distribution) in LENT_VERSIONS.get(distribution, ())
    except metadata.PackageNotFoundError:
        return False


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
    :data:`IMPORTED_BY_THEIR_PARENT`); returns the names deferred. Where a deferred module lends names
    to an importer of :data:`LENT_NAMES` not imported yet, a finder at the head of ``sys.meta_path``
    lends them to its import (:class:`_LendingFinder`).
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
    lending = {importer: {m: n for m, n in lent.items() if m in done} for importer, lent in LENT_NAMES.items()
               if importer not in sys.modules}
    lending = {importer: lent for importer, lent in lending.items() if lent}
    if lending:
        sys.meta_path.insert(0, _LendingFinder(lending))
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
    "DEFERRED", "IMPORTED_BY_THEIR_PARENT", "LENT_NAMES", "LENT_VERSIONS", "SCIPY_DOC_VERSIONS", "DeferredModule",
    "DeferredName", "UnrenderedDoc", "defer", "is_loaded", "skip_scipy_doc_notes",
]
