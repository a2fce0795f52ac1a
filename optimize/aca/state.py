"""The optimiser's state as a versioned, strict-JSON dictionary (NaN as null, infinities as
"inf"/"-inf"), complete enough to continue a run bit for bit (the rng's PCG64 state included)."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..io import from_jsonable, jsonable
from .options import ACAOptions
from .pattern_search import PatternSearch

STATE_VERSION = 2  # 2: the polish (pattern search)


def state_dict(optimizer) -> dict:
    """JSON-serialisable snapshot of everything needed to continue.

    May be taken at any time, also between ask and tell (the pending batch
    is included). Strict JSON: NaN is stored as null and infinities as the
    strings "inf" / "-inf".
    """
    def arr(a: np.ndarray) -> list:
        a = np.asarray(a, dtype=float)
        return a.tolist() if np.isfinite(a).all() else jsonable(a, nonfinite=True)  # the walk only when needed

    def ints(a: np.ndarray) -> list:
        return [int(i) for i in np.asarray(a).reshape(-1)]

    pending = None
    p = optimizer._pending
    if p is not None:
        pending = {"kind": p["kind"], "X": arr(p["X"]), "X_shape": list(p["X"].shape)}
        if p["kind"] == "init":
            pending["slots"] = ints(p["slots"])
        elif p["kind"] == "iter":
            pending.update(inf_X=arr(p["inf_X"]), known=arr(p["known"]),
                           inf_eval=ints(p["inf_eval"]), sup_eval=ints(p["sup_eval"]))
    return {
        "version": STATE_VERSION,
        "options": optimizer.options.to_dict(),
        "lower": arr(optimizer.lower), "upper": arr(optimizer.upper),
        "periodic": [bool(b) for b in optimizer.periodic],
        "seed": optimizer.seed,
        "rng_state": jsonable(optimizer.rng.bit_generator.state),
        "X": arr(optimizer.X), "values": arr(optimizer.values),
        "age": ints(optimizer.age), "pheromone": arr(optimizer.pheromone),
        "nit": optimizer.nit, "nfev": optimizer.nfev, "n_failed": optimizer.n_failed,
        "history": arr(optimizer.history),
        "phase": optimizer._phase,
        "init_todo": ints(optimizer._init_todo),
        "init_round": optimizer._init_round,
        "pending": pending,
        "polish": None if optimizer.polish is None else optimizer.polish.state_dict(),
    }

def from_state_dict(state: dict, cls: type):
    """Rebuild an optimizer from :meth:`state_dict` (also after a JSON round trip)."""
    if state.get("version") != STATE_VERSION:
        raise ValueError(f"unsupported state version {state.get('version')!r} "
                         f"(expected {STATE_VERSION})")

    def farr(x: Any, shape: Any) -> np.ndarray:
        return np.array(from_jsonable(x), dtype=float).reshape(shape)

    def iarr(x: Any) -> np.ndarray:
        return np.array(x, dtype=int).reshape(-1)

    opt = cls(from_jsonable(state["lower"]), from_jsonable(state["upper"]), state["periodic"],
              ACAOptions.from_dict(state["options"]), seed=state["seed"])
    n, d = opt.options.n_ants, opt.dim
    opt.rng.bit_generator.state = state["rng_state"]
    opt.X = farr(state["X"], (n, d))
    opt.values = farr(state["values"], n)
    opt.age = iarr(state["age"])
    opt.pheromone = farr(state["pheromone"], n)
    opt.nit = int(state["nit"])
    opt.nfev = int(state["nfev"])
    opt.n_failed = int(state["n_failed"])
    opt.history = [float(h) for h in from_jsonable(state["history"])]
    if state["phase"] not in ("init", "run"):
        raise ValueError(f"state: unknown phase {state['phase']!r}")
    opt._phase = state["phase"]
    opt._init_todo = iarr(state["init_todo"])
    opt._init_round = int(state["init_round"])
    p = state["pending"]
    if p is None:
        opt._pending = None
    elif p["kind"] == "init":
        opt._pending = {"kind": "init", "X": farr(p["X"], p["X_shape"]),
                        "slots": iarr(p["slots"])}
    elif p["kind"] == "polish":
        opt._pending = {"kind": "polish", "X": farr(p["X"], p["X_shape"])}
    else:
        m = opt.options.n_ants - opt.options.n_superior
        opt._pending = {"kind": "iter", "X": farr(p["X"], p["X_shape"]),
                        "inf_X": farr(p["inf_X"], (m, d)), "known": farr(p["known"], m),
                        "inf_eval": iarr(p["inf_eval"]), "sup_eval": iarr(p["sup_eval"])}
    if state["polish"] is not None:
        opt.polish = PatternSearch.from_state_dict(state["polish"])
    return opt
