r"""The neural-physics surrogate ``f(P, q, o)`` and the energy ``E_phys = -f(P, q, o)``.

``f`` is the probability that a precise grasp with posture ``q`` on the covered hand of contact plane
``P`` holds object ``o`` in simulation, learned from a design dataset (:mod:`p2popt.learn.phys_data`):

    f(P, q, o) = sigmoid(h([z(o), (u - mu) / sigma])),   u = [n (3), d, q_ti (k)]

* ``z(o)``: the PointNet encoding of the object's canonical cloud (:mod:`p2popt.learn.encoding`), computed
  once per object (a numeric (e_m,) vector, also inside an NLP);
* ``n``: the plane's unit normal in the wrist frame (thumb side to index side), ``d = n^T p`` [m] its offset
  from the wrist origin (the same for any point ``p`` of the plane);
* ``q_ti``: the thumb then index joints [rad] (the hand's ``q_indices`` order);
* ``h``: the MLP head (256, 128) with SiLU activations (smooth, so ``E_phys`` has exact, continuous
  derivatives in CasADi); ``mu``, ``sigma`` standardise ``u`` with the training data's statistics.

The surrogate is a :class:`~p2popt.learn.model.PointNetMLP` ``.npz`` (``meta.kind = "phys"``). Training
(:func:`fit_phys`, needs torch) minimises the unweighted binary cross-entropy of the ``held`` outcomes
(so probabilities stay calibrated), split by object: the held-out objects' records are never trained on.

Inside an NLP, ``E_phys`` is :meth:`PhysSurrogate.casadi_energy`; :func:`plane_phys_term` makes the plane
NLP term over a batch of objects (one shared plane, one thumb/index posture variable per object) and
:func:`precise_phys_term` the term of a precise grasp on a covered hand (its plane fixed, ``q`` the grasp's).
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from p2popt.errors import BadInputError
from p2popt.learn.encoding import LENGTH_SCALE, object_cloud
from p2popt.learn.model import PointNetMLP, sigmoid

__all__ = [
    "PhysSurrogate",
    "builtin_phys_path",
    "calibration",
    "features",
    "fit_phys",
    "load_phys",
    "load_records",
    "phys_designed_hand",
    "plane_phys_term",
    "precise_phys_term",
    "roc_auc",
    "split_by_object",
    "write_manifest",
]

#: Points per cloud.
N_POINTS = 256
#: Resampled clouds per training object.
TRAIN_CLOUDS = 8
KIND = "phys"


def builtin_phys_path(hand: str) -> Path:
    """Path of the shipped surrogate of a built-in hand (``p2popt/learn/data/phys_<hand>.npz``).

    Raises:
        BadInputError: none is shipped for that hand.
    """
    data = resources.files("p2popt.learn") / "data"
    path = Path(str(data / f"phys_{hand}.npz"))
    if not path.is_file():
        have = sorted(p.name.removeprefix("phys_").removesuffix(".npz") for p in Path(str(data)).glob("phys_*.npz"))
        raise BadInputError(
            f"no built-in physics surrogate for hand {hand!r}; shipped for: {', '.join(have) or 'none'}"
        )
    return path


def features(normal, offset, q_ti) -> np.ndarray:
    """The surrogate's extra inputs ``u = [n (3), d, q_ti (k)]`` (module docstring); broadcasts over rows."""
    n = np.atleast_2d(np.asarray(normal, dtype=float))
    d = np.asarray(offset, dtype=float).reshape(-1, 1)
    q = np.atleast_2d(np.asarray(q_ti, dtype=float))
    rows = max(len(n), len(d), len(q))
    return np.concatenate([np.broadcast_to(n, (rows, 3)), np.broadcast_to(d, (rows, 1)),
                           np.broadcast_to(q, (rows, q.shape[1]))], axis=1)


@dataclass(frozen=True)
class PhysSurrogate:
    """A trained physics surrogate (module docstring).

    Attributes:
        model: the network (one logit; ``3 + 1 + k`` extra inputs).
        hand: the (bare) hand it was trained for.
        n_points: points per cloud.
        length_scale: canonical length unit [m].
        source: the file it was loaded from.
    """

    model: PointNetMLP
    hand: str
    n_points: int = N_POINTS
    length_scale: float = LENGTH_SCALE
    source: str = ""

    def __post_init__(self) -> None:
        if self.model.n_outputs != 1 or self.model.n_extra < 5:
            raise BadInputError("a physics surrogate has one output and 4 + k extra inputs (n, d, q_ti)")

    @property
    def n_joints(self) -> int:
        """Number of thumb + index joints ``k`` it takes."""
        return self.model.n_extra - 4

    def encode(self, obj, seed: int = 0) -> np.ndarray:
        """The object encoding ``z(o)`` (e_m,) of a :class:`~p2popt.objects.GraspObject` (once per object)."""
        return self.model.encode(object_cloud(obj, self.n_points, seed, self.length_scale))

    def logit(self, z: np.ndarray, normal, offset, q_ti) -> np.ndarray:
        """Logits (rows,) of an encoding and planes/postures (broadcast over rows)."""
        u = features(normal, offset, q_ti)
        return self.model.head_forward(np.broadcast_to(z, (len(u), len(z))), u)[:, 0]

    def probability(self, z: np.ndarray, normal, offset, q_ti) -> np.ndarray:
        """``f(P, q, o)`` (rows,) in [0, 1]."""
        return sigmoid(self.logit(z, normal, offset, q_ti))

    def casadi_probability(self, z: np.ndarray, normal, offset, q_ti):
        """``f(P, q, o)`` as a CasADi expression of symbolic ``normal`` (3x1), ``offset`` (1x1), ``q_ti`` (kx1)."""
        import casadi as ca

        s = self.model.casadi_head(z, ca.vertcat(normal, offset, q_ti))
        return 1.0 / (1.0 + ca.exp(-s))

    def casadi_energy(self, z: np.ndarray, normal, offset, q_ti):
        """``E_phys = -f(P, q, o)`` as a CasADi expression (see :meth:`casadi_probability`)."""
        return -self.casadi_probability(z, normal, offset, q_ti)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the surrogate ``.npz`` (its settings in the model's ``meta``)."""
        meta = {**self.model.meta, "kind": KIND, "hand": self.hand, "n_points": self.n_points,
                "length_scale": self.length_scale, "inputs": "n (3), d = n.p [m], q_thumb, q_index [rad]",
                "output": "logit of the simulated hold probability"}
        m = self.model
        return PointNetMLP(m.encoder, m.head, m.activation, m.extra_mean, m.extra_std, meta).save(path)


def load_phys(spec: str | os.PathLike, hand: str = "xhand") -> PhysSurrogate:
    """Load a surrogate file, or ``builtin`` (the shipped one for ``hand``).

    Raises:
        BadInputError: missing/invalid file, or a model that is not a physics surrogate.
    """
    path = builtin_phys_path(hand) if str(spec) == "builtin" else Path(spec)
    model = PointNetMLP.load(path)
    m = model.meta
    if m.get("kind") != KIND:
        raise BadInputError(f"'{path}' is a {m.get('kind', 'unknown')} model, not a physics surrogate")
    return PhysSurrogate(model, str(m["hand"]), int(m["n_points"]), float(m["length_scale"]), str(path))


# ---------------------------------------------------------------------- metrics
def roc_auc(y: np.ndarray, p: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney, ties counted half); ``nan`` with a single class."""
    y = np.asarray(y, dtype=bool)
    p = np.asarray(p, dtype=float)
    pos, neg = p[y], p[~y]
    if not len(pos) or not len(neg):
        return float("nan")
    order = np.argsort(np.concatenate([pos, neg]), kind="mergesort")
    allv = np.concatenate([pos, neg])[order]
    ranks = np.empty(len(allv))
    i = 0
    while i < len(allv):  # average ranks of ties
        j = i
        while j + 1 < len(allv) and allv[j + 1] == allv[i]:
            j += 1
        ranks[i : j + 1] = 0.5 * (i + j) + 1.0
        i = j + 1
    r = np.empty(len(allv))
    r[order] = ranks
    return float((r[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def log_loss(y: np.ndarray, p: np.ndarray) -> float:
    """Mean binary cross-entropy [nats] (probabilities clipped to [1e-7, 1 - 1e-7])."""
    p = np.clip(np.asarray(p, dtype=float), 1e-7, 1 - 1e-7)
    y = np.asarray(y, dtype=float)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))


def calibration(y: np.ndarray, p: np.ndarray, bins: int = 5) -> list[dict]:
    """Reliability table: per equal-width probability bin, ``count``, mean ``predicted``, ``observed`` rate."""
    y = np.asarray(y, dtype=float)
    p = np.asarray(p, dtype=float)
    edges = np.linspace(0.0, 1.0, bins + 1)
    out = []
    for k in range(bins):
        m = (p >= edges[k]) & ((p < edges[k + 1]) if k < bins - 1 else (p <= 1.0))
        out.append({"bin": [float(edges[k]), float(edges[k + 1])], "count": int(m.sum()),
                    "predicted": float(p[m].mean()) if m.any() else None,
                    "observed": float(y[m].mean()) if m.any() else None})
    return out


def scores(y: np.ndarray, p: np.ndarray, base_rate: float) -> dict:
    """ROC-AUC, log loss, Brier score and accuracy of ``p``, and of the constant ``base_rate`` predictor."""
    y = np.asarray(y, dtype=float)
    p = np.asarray(p, dtype=float)
    c = np.full(len(y), base_rate)
    return {"records": len(y), "positives": int(y.sum()), "roc_auc": roc_auc(y, p), "log_loss": log_loss(y, p),
            "brier": float(np.mean((p - y) ** 2)), "accuracy": float(np.mean((p >= 0.5) == (y >= 0.5))),
            "constant": {"p": base_rate, "log_loss": log_loss(y, c), "brier": float(np.mean((c - y) ** 2)),
                         "accuracy": float(np.mean((c >= 0.5) == (y >= 0.5))), "roc_auc": 0.5},
            "calibration": calibration(y, p)}


# ---------------------------------------------------------------------- data and training
def load_records(folder: str | os.PathLike) -> tuple[list[dict], dict]:
    """``(records, phys.json)`` of a design dataset (``records.jsonl``, written by every run).

    Raises:
        BadInputError: not a design dataset, or no record yet.
    """
    import json

    from p2popt.learn.phys_data import RECORDS, read_description

    desc = read_description(folder)
    path = Path(folder) / RECORDS
    recs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    if not recs:
        raise BadInputError(f"'{folder}' has no records yet; run 'p2popt design dataset' on it")
    return recs, desc


def write_manifest(folder: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Write a dataset's data manifest: its ``phys.json`` (plane files relative to the dataset folder) and every
    record's plane, object, start, inputs and outcome, as one JSON file.
    """
    import json

    records, desc = load_records(folder)
    base = Path(folder).resolve()
    planes = []
    for p in desc["planes"]:
        hand = p.get("hand")
        if hand:
            try:
                hand = str(Path(hand).resolve().relative_to(base))
            except ValueError:
                hand = Path(hand).name
        planes.append({**p, "hand": hand})
    keep = ("plane", "object", "start", "normal", "offset", "q_ti", "valid_pre_sim", "held")
    doc = {"description": {**desc, "planes": planes}, "records": [{k: r[k] for k in keep} for r in records]}
    path = Path(path)
    path.write_text(json.dumps(doc) + "\n")
    return path


def split_by_object(objects: Sequence[str], test_fraction: float = 0.25, seed: int = 0) -> tuple[list, list]:
    """``(train, test)`` object lists: ``max(1, round(test_fraction * n))`` objects held out (none when 0)."""
    if not 0.0 <= test_fraction < 1.0:
        raise BadInputError(f"the test fraction must be in [0, 1), got {test_fraction}")
    objs = list(dict.fromkeys(objects))
    k = 0 if test_fraction == 0 else max(1, int(round(test_fraction * len(objs))))
    if k >= len(objs):
        raise BadInputError(f"{len(objs)} objects cannot be split with {k} held out; add objects")
    test = set(np.random.default_rng(seed).permutation(len(objs))[:k].tolist())
    return [o for i, o in enumerate(objs) if i not in test], [o for i, o in enumerate(objs) if i in test]


def _arrays(records: Sequence[dict], index: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = np.array([[*r["normal"], r["offset"], *r["q_ti"]] for r in records], dtype=float)
    y = np.array([float(r["held"]) for r in records])
    ci = np.array([index[r["object"]] for r in records], dtype=np.int64)
    return u, y, ci


def fit_phys(
    folder: str | os.PathLike,
    test_fraction: float = 0.25,
    split_seed: int = 0,
    settings=None,
    n_points: int = N_POINTS,
    train_clouds: int = TRAIN_CLOUDS,
    progress=None,
    epoch_progress=None,
    test_objects: Sequence[str] | None = None,
) -> tuple[PhysSurrogate, dict]:
    """Train the surrogate on a design dataset and score it on held-out objects.

    Args:
        folder: the design dataset.
        test_fraction: share of the objects held out (split by object).
        split_seed: seed of the split.
        settings: :class:`p2popt.learn.train.TrainSettings` (default: 150 epochs, SiLU head).
        n_points: points per cloud.
        train_clouds: resampled clouds per object.
        progress: called with one line of text per step.
        epoch_progress: called as ``epoch_progress(epoch, {"loss", "val_loss"})`` after each epoch.
        test_objects: hold out exactly these objects instead of a random split.

    Returns:
        ``(surrogate, report)``; ``report`` has the split, the loss curves (``loss``, ``val_loss`` per
        epoch), and ``test``/``train`` scores (:func:`scores`: ROC-AUC, log loss, Brier, accuracy,
        calibration, and the constant predictor's figures).
    """
    from p2popt.hands import load_hand
    from p2popt.learn.switcher import load_labelled_object
    from p2popt.learn.train import TrainSettings

    say = progress or (lambda _m: None)
    records, desc = load_records(folder)
    settings = settings or TrainSettings(epochs=150, activation="silu", batch=64, lr=1e-3)
    objects = list(dict.fromkeys(r["object"] for r in records))
    if test_objects is not None:
        test = [o for o in objects if o in set(test_objects)]
        train = [o for o in objects if o not in set(test)]
        if not test or not train:
            raise BadInputError(f"the test objects must be some but not all of the dataset's: {', '.join(objects)}")
    else:
        train, test = split_by_object(objects, test_fraction, split_seed)
    index = {o: i for i, o in enumerate(objects)}
    t0 = time.perf_counter()
    objs = {o: load_labelled_object(o, table=True) for o in objects}
    clouds = np.stack([[object_cloud(objs[o], n_points, s) for s in range(train_clouds)] for o in objects])
    tr = [r for r in records if r["object"] in set(train)]
    te = [r for r in records if r["object"] in set(test)]
    u, y, ci = _arrays(tr, index)
    if len(set(y.tolist())) < 2:
        raise BadInputError("the training records are all one outcome; nothing to learn (add planes or objects)")
    say(f"{len(records)} records, {len(objects)} objects ({len(train)} train: {len(tr)} records; {len(test)} held "
        f"out: {len(te)} records: {', '.join(test)}); clouds in {time.perf_counter() - t0:.1f} s")
    n_ti = len(tr[0]["q_ti"])
    hand = load_hand(desc["hand"])
    if n_ti != len(hand.thumb.q_indices) + len(hand.index.q_indices):
        raise BadInputError(f"records have {n_ti} thumb/index joints, hand {desc['hand']} has another number")
    val = None
    if te:
        ue, ye, cie = _arrays(te, index)
        val = (clouds, ye, ue, cie)
    history: dict = {}
    meta = {"dataset": {"records": len(records), "objects": objects, "train_objects": train, "test_objects": test,
                        "planes": len(desc["planes"]), "settings": desc["settings"]}, "train": asdict(settings)}
    from p2popt.learn.train import train_binary

    t0 = time.perf_counter()
    model, _ = train_binary(clouds, y, np.ones(len(y)), settings, meta, epoch_progress, extra=u, cloud_index=ci,
                            validation=val, history=history)
    train_s = time.perf_counter() - t0
    sur = PhysSurrogate(model, desc["hand"], n_points, LENGTH_SCALE, "")
    say(f"trained {settings.epochs} epochs in {train_s:.1f} s")
    base = float(y.mean())
    enc = {o: sur.encode(objs[o]) for o in objects}
    report: dict = {"records": len(records), "objects": len(objects), "train_objects": train, "test_objects": test,
                    "train_records": len(tr), "test_records": len(te), "train_seconds": train_s,
                    "loss_curve": history.get("loss", []), "val_loss_curve": history.get("val_loss", [])}
    for part, rs in (("train", tr), ("test", te)):
        if not rs:
            continue
        p = np.concatenate([sur.probability(enc[r["object"]], r["normal"], r["offset"], r["q_ti"]) for r in rs])
        report[part] = scores(np.array([r["held"] for r in rs], dtype=float), p, base)
        report[part]["per_object"] = {
            o: {"records": int(sum(r["object"] == o for r in rs)),
                "held": float(np.mean([r["held"] for r in rs if r["object"] == o])),
                "predicted": float(np.mean([pi for pi, r in zip(p, rs, strict=True) if r["object"] == o]))}
            for o in dict.fromkeys(r["object"] for r in rs)}
    summary = {k: report[k] for k in ("records", "objects", "train_records", "test_records", "test_objects")}
    if "test" in report:
        summary["test"] = {k: report["test"][k] for k in ("roc_auc", "log_loss", "brier", "accuracy")}
        summary["test"]["constant_log_loss"] = report["test"]["constant"]["log_loss"]
    model = PointNetMLP(model.encoder, model.head, model.activation, model.extra_mean, model.extra_std,
                        {**model.meta, "summary": summary})
    return PhysSurrogate(model, desc["hand"], n_points, LENGTH_SCALE, ""), report


# ---------------------------------------------------------------------- NLP terms
def plane_phys_term(
    surrogate: PhysSurrogate, hand, objects: Sequence, weight: float = 0.01, name: str = "phys", spread: float = 1.0
):
    """The plane-NLP term ``E_phys = -(1/m) sum_o f(P, q_o, o)`` over a batch of ``m`` objects.

    The plane ``P`` (``n`` and ``d = n^T p``) is the NLP's shared plane; every object gets its own thumb/index
    posture variables ``q_o`` (term variables, started at the training postures' mean ``mu_q`` and kept
    within the joint limits and ``mu_q +- spread sigma_q``, where the surrogate has seen data: free postures
    drift to where it extrapolates a certain hold);
    the encodings ``z(o)`` are computed here, once. Returns a :class:`~p2popt.problems.plane.PlaneTerm`.
    """
    import casadi as ca

    from p2popt.problems.plane import PlaneTerm

    if surrogate.hand != hand.name and not hand.name.startswith(surrogate.hand):
        raise BadInputError(f"the surrogate was trained for hand {surrogate.hand}, not {hand.name}")
    idx = np.concatenate([hand.thumb.q_indices, hand.index.q_indices]).astype(int)
    if len(idx) != surrogate.n_joints:
        raise BadInputError(f"the surrogate takes {surrogate.n_joints} thumb/index joints, {hand.name} has {len(idx)}")
    if not objects:
        raise BadInputError("E_phys over a batch needs at least one object")
    zs = [surrogate.encode(o) for o in objects]
    k = len(idx)
    lo, hi = hand.lower[idx], hand.upper[idx]
    mu, sd = surrogate.model.extra_mean[4:], surrogate.model.extra_std[4:]
    lo, hi = np.maximum(lo, mu - spread * sd), np.minimum(hi, mu + spread * sd)
    q0 = np.clip(mu, lo, hi)

    def build(sym, _params):
        v = sym.term_vars[name]
        d = ca.dot(sym.normal, sym.point)
        total = ca.SX(0)
        for m, z in enumerate(zs):
            total += surrogate.casadi_energy(z, sym.normal, d, v[m * k : (m + 1) * k])
        return total / len(zs)

    m = len(zs)
    return PlaneTerm(name, build, weight=weight, n_vars=m * k, lower=tuple(np.tile(lo, m)),
                     upper=tuple(np.tile(hi, m)), start=tuple(np.tile(q0, m)))


def precise_phys_term(surrogate: PhysSurrogate, hand, obj, normal, offset, weight: float = 1e-3):
    """The precise-grasp term ``-f(P, q, o)`` for a covered hand with plane ``(normal, offset)`` (wrist frame)
    and object ``obj``: a :class:`~p2popt.problems.precise.GraspTerm` of the thumb/index joints ``q_ti``.
    """
    from p2popt.problems.precise import GraspTerm

    if not hand.name.startswith(surrogate.hand):
        raise BadInputError(f"the surrogate was trained for hand {surrogate.hand}, not {hand.name}")
    idx = np.concatenate([hand.thumb.q_indices, hand.index.q_indices])
    if len(idx) != surrogate.n_joints:
        raise BadInputError(f"the surrogate takes {surrogate.n_joints} thumb/index joints, {hand.name} has {len(idx)}")
    z = surrogate.encode(obj)
    n = np.asarray(normal, dtype=float)

    def build(qv):
        return surrogate.casadi_energy(z, n, float(offset), qv)

    return GraspTerm("phys", build, weight)


def phys_designed_hand(
    hand,
    surrogate: str | os.PathLike = "builtin",
    objects: Sequence[str] | None = None,
    weight: float = 0.01,
    inits: int = 20,
    seed: int = 0,
    cache_dir: str | os.PathLike | None = None,
):
    """``hand`` wearing the covers of its co-designed plane (geometric energies + ``E_phys`` over ``objects``),
    designed once and cached on disk like :func:`p2popt.design.designed_hand`.

    Args:
        hand: the bare hand.
        surrogate: a surrogate file or ``builtin``.
        objects: the batch of the co-design (default: the surrogate's training objects, so that the
            objects a benchmark grasps are never the ones the plane was designed on).
        weight: weight of ``E_phys``.
        inits: starts of the plane NLP (limited-memory Hessian).
        seed: seed of the starts.
        cache_dir: design cache folder (default ``$P2POPT_CACHE/designs`` or ``~/.cache/p2popt/designs``).
    """
    import hashlib
    import json
    import shutil
    import tempfile
    from dataclasses import replace

    from p2popt import __version__
    from p2popt.design import hand_with_design
    from p2popt.design.run import _cache_root, run_plane_design
    from p2popt.objects import load_object
    from p2popt.problems.plane import PLANE_SOLVER, PlaneSettings

    sur = load_phys(surrogate, hand.name)
    names = list(objects) if objects is not None else list(sur.model.meta["dataset"]["train_objects"])
    h = hashlib.sha256()
    h.update(Path(hand.urdf_path).read_bytes())
    h.update(Path(sur.source).read_bytes())
    h.update(json.dumps([names, weight, inits, seed, __version__]).encode())
    root = Path(cache_dir) if cache_dir is not None else _cache_root() / "designs"
    final = root / f"{hand.name}-phys-{h.hexdigest()[:16]}"
    if not (final / "design.json").is_file():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{hand.name}-phys-", dir=root))
        try:
            objs = [load_object(o, table=True) for o in names]
            settings = PlaneSettings(solver=replace(PLANE_SOLVER, hessian="limited-memory", max_iter=300))
            run_plane_design(hand, inits, seed, tmp / "design.json", tmp, settings=settings,
                             terms=[plane_phys_term(sur, hand, objs, weight)])
            try:
                tmp.rename(final)
            except OSError:
                pass
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return hand_with_design(hand, final / "design.json", out_dir=final)
