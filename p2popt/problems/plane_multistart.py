"""The multi-start of the contact-plane design (:mod:`p2popt.problems.plane`): deterministic starts
solved in this process, in forked workers that inherit the built NLP, or on a dask cluster
(:mod:`p2popt.parallel`); the kept designs are polished and ranked.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace

import numpy as np

from p2popt import __version__
from p2popt.errors import BadInputError
from p2popt.parallel import check_backend, dask_client, fork_map
from p2popt.problems.plane_records import PlaneDesign, PlaneResult, rank_design

__all__ = ["PlaneMultiStart"]


class PlaneMultiStart:
    """The multi-start half of :class:`~p2popt.problems.plane.ContactPlaneProblem` (it provides
    ``solve_start``, ``params``, ``core_of``, ``weights_of``, ``hand``, ``settings`` and ``terms``).
    """

    def polish(self, design: PlaneDesign, p: np.ndarray | None = None) -> PlaneDesign:
        """Re-solve a design from where it stopped with the polish rounds (see :class:`PlaneSettings`).

        The record keeps the design's start index; iterations and time add up.
        """
        if not design.success:
            return design
        core = self.core_of(design.normal, design.point, design.q)
        v0 = np.concatenate([np.asarray(design.term_vars[t.name], dtype=float) for t in self.terms if t.n_vars]
                            or [np.zeros(0)])
        out = self.solve_start(design.start, x0=core, p=p, polish=True, v0=v0 if len(v0) else None)
        return replace(
            out, iterations=out.iterations + design.iterations, solve_time=out.solve_time + design.solve_time
        )

    def solve(
        self,
        inits: int = 1000,
        seed: int = 0,
        top_k: int = 10,
        workers: int = 1,
        backend: str = "processes",
        weights: dict[str, float] | None = None,
        term_params: dict[str, Sequence[float]] | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> PlaneResult:
        """Multi-start: solve ``inits`` deterministic starts and keep the ``top_k`` best designs.

        Args:
            inits: number of starts (start ``k`` with ``seed`` is always the same initial guess).
            seed: seed of the starts.
            top_k: designs kept (converged first, by total energy).
            workers: processes (1 = in this process). Results do not depend on it.
            backend: ``processes`` (fork-based :mod:`multiprocessing`, each worker inherits the built
                NLP) or ``dask`` (a local ``dask.distributed`` cluster; each worker builds the NLP once).
            weights: energy weight overrides (see :meth:`params`).
            term_params: extra-term parameters (see :meth:`params`).
            progress: called as ``progress(done, inits)`` after each start (in-process) or chunk (workers).

        Raises:
            BadInputError: invalid counts or backend.
        """
        if inits < 1 or top_k < 1:
            raise BadInputError("inits and top_k must be >= 1")
        check_backend(backend, workers)
        p = self.params(weights, term_params)
        t0 = time.perf_counter()
        starts = list(range(inits))
        if workers == 1 or inits < 2 * workers:
            designs = []
            for k in starts:
                designs.append(self.solve_start(k, seed, p=p))
                if progress is not None:
                    progress(k + 1, inits)
            workers = 1
        elif backend == "processes":
            designs = _solve_processes(self, starts, seed, p, workers, progress)
        else:
            designs = _solve_dask(self, starts, seed, p, workers, progress)
        designs.sort(key=rank_design)
        # polish the kept designs from where they stopped (polishing can reorder them), then re-rank
        head = [self.polish(d, p) for d in designs[:top_k]]
        designs = sorted(head, key=rank_design) + designs[top_k:]
        wall = time.perf_counter() - t0
        settings = {**asdict(self.settings), "weights": self.weights_of(p)}
        if self.terms:
            settings["terms"] = {
                t.name: list(map(float, (term_params or {}).get(t.name, t.default_params))) for t in self.terms
            }
        return PlaneResult(
            hand=self.hand.name,
            hand_source=self.hand.source or str(self.hand.urdf_path),
            joint_names=tuple(self.hand.joint_names),
            seed=int(seed),
            inits=int(inits),
            settings=settings,
            designs=tuple(designs[:top_k]),
            n_success=sum(d.success for d in designs),
            totals=tuple(sorted(d.total for d in designs)),
            wall_time=wall,
            workers=int(workers),
            version=__version__,
        )


# ---------------------------------------------------------------------- fan-out (p2popt.parallel)
def _chunks(starts: list[int], n: int) -> list[list[int]]:
    size = max(1, min(50, math.ceil(len(starts) / (4 * n))))
    return [starts[i : i + size] for i in range(0, len(starts), size)]


def _run_chunk(problem, task: tuple[list[int], int, np.ndarray]) -> list[PlaneDesign]:
    starts, seed, p = task
    return [problem.solve_start(k, seed, p=p) for k in starts]


def _solve_processes(problem, starts, seed, p, workers, progress) -> list[PlaneDesign]:
    """Forked workers that inherit the built NLP (no pickling of CasADi objects)."""
    out: list[PlaneDesign] = []
    tasks = [(c, seed, p) for c in _chunks(starts, workers)]
    for _, res in fork_map(_run_chunk, problem, tasks, workers):
        out.extend(res)
        if progress is not None:
            progress(len(out), len(starts))
    return out


_BUILT: dict = {}


def _dask_chunk(spec: tuple, starts: list[int], seed: int, p: np.ndarray) -> list[PlaneDesign]:
    """Worker side of the dask backend: build the NLP once per worker process, then solve."""
    key = spec[0]
    problem = _BUILT.get(key)
    if problem is None:
        _, cls, hand, settings, terms = spec
        problem = _BUILT[key] = cls(hand, settings, terms)
    return [problem.solve_start(k, seed, p=p) for k in starts]


def _solve_dask(problem, starts, seed, p, workers, progress) -> list[PlaneDesign]:
    from distributed import as_completed

    spec = (f"{id(problem)}-{time.time_ns()}", type(problem), problem.hand, problem.settings, problem.terms)
    out: list[PlaneDesign] = []
    with dask_client(workers) as client:
        spec_f = client.scatter(spec, broadcast=True)
        futures = [client.submit(_dask_chunk, spec_f, c, seed, p, pure=False) for c in _chunks(starts, workers)]
        for fut in as_completed(futures):
            out.extend(fut.result())
            if progress is not None:
                progress(len(out), len(starts))
    return out
