"""Constants of the ACA: a frozen dataclass, validated when made, with a dict codec."""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

from .pattern_search import MAX_STEP


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


# the paper's chosen (crossover Pc, mutation Pm): the ACA's defaults, the compared ACA, the
# setting `engine-mount run` uses and the one the significance tests single out
PAPER_CHOICE = (0.6, 0.05)


@dataclass(frozen=True)
class ACAOptions:
    """Constants of the ACA. Defaults: paper value where the paper gives one.

    n_ants
        Population size (paper: 20 solutions).
    n_superior
        Number of superior solutions, ranks 1..n_superior (paper: 12).
    n_diffusion
        Number of worst solutions rebuilt by trail diffusion (paper: 2, i.e. 19-20).
        The remaining inferior solutions (paper: 13-18) undergo crossover /
        random walk and mutation.
    crossover
        Crossover (random-walk replacement) probability Pc (paper: 0.6, best of 0.6-0.8).
    mutation
        Per-variable mutation probability Pm (paper: 0.05, best of 0.03-0.05).
    iterations
        Number of iterations (paper: 50); also the denominator of T.
    mutation_exponent
        b of the non-uniform mutation (choice: 5, Michalewicz's value).
    k1, k2
        Local-search limiting step Ls = k1 - age * k2, as a fraction of each
        variable's range (choice: 0.1 and 0.01; paper only requires K1 > K2).
    initial_age, age_min, age_max
        Age of a new ant and the bounds of the age (choice: 0, 0, 9, so that
        Ls stays in [0.01, 0.1] of the range).
    initial_pheromone, pheromone_min, pheromone_max
        Pheromone of a new ant and its bounds (choice: 1.0, 0.1, 1.0; the
        average pheromone is compared with a uniform number in [0, 1)).
    init_retries
        How many times an initial solution whose evaluation failed (NaN) is
        re-drawn before giving up (choice: 10).
    polish_evaluations
        Evaluations of a pattern search from the best solution once the
        iterations are done (:mod:`.pattern_search`; not in the paper: 0, the
        default, is the paper's ACA alone).
    polish_step, polish_min_step
        Its first poll step and the step at which it stops, as fractions of
        each variable's range (choice: 0.05, half the largest local-search
        step Ls, and 1e-6).
    """

    n_ants: int = 20
    n_superior: int = 12
    n_diffusion: int = 2
    crossover: float = PAPER_CHOICE[0]
    mutation: float = PAPER_CHOICE[1]
    iterations: int = 50
    mutation_exponent: float = 5.0
    k1: float = 0.1
    k2: float = 0.01
    initial_age: int = 0
    age_min: int = 0
    age_max: int = 9
    initial_pheromone: float = 1.0
    pheromone_min: float = 0.1
    pheromone_max: float = 1.0
    init_retries: int = 10
    polish_evaluations: int = 0
    polish_step: float = 0.05
    polish_min_step: float = 1e-6

    def __post_init__(self) -> None:
        def fail(name: str, allowed: str) -> None:
            raise ValueError(
                f"ACAOptions.{name} = {getattr(self, name)!r} is invalid: {allowed}"
            )

        for name in ("n_ants", "n_superior", "n_diffusion", "iterations",
                     "initial_age", "age_min", "age_max", "init_retries", "polish_evaluations"):
            if not _is_int(getattr(self, name)):
                fail(name, "must be an integer")
        for name in ("crossover", "mutation", "mutation_exponent", "k1", "k2",
                     "initial_pheromone", "pheromone_min", "pheromone_max", "polish_step", "polish_min_step"):
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v):
                fail(name, "must be a finite real number")

        if self.n_ants < 4:
            fail("n_ants", "must be >= 4")
        if not 2 <= self.n_superior <= self.n_ants - 2:
            fail("n_superior", f"must be in [2, n_ants - 2] = [2, {self.n_ants - 2}]")
        n_inferior = self.n_ants - self.n_superior
        if not 0 <= self.n_diffusion <= n_inferior:
            fail("n_diffusion", f"must be in [0, n_ants - n_superior] = [0, {n_inferior}]")
        n_walk = n_inferior - self.n_diffusion
        if n_walk > self.n_superior:
            fail("n_superior",
                 f"must be >= the number of crossover/mutation solutions "
                 f"n_ants - n_superior - n_diffusion = {n_walk} (superior solutions "
                 f"are picked without reuse); raise n_superior or n_diffusion")
        if not 0.0 <= self.crossover <= 1.0:
            fail("crossover", "must be in [0, 1]")
        if not 0.0 <= self.mutation <= 1.0:
            fail("mutation", "must be in [0, 1]")
        if self.iterations < 1:
            fail("iterations", "must be >= 1")
        if self.mutation_exponent < 0.0:
            fail("mutation_exponent", "must be >= 0")
        if self.k2 < 0.0:
            fail("k2", "must be >= 0")
        if not self.k1 > self.k2:
            fail("k1", f"must be > k2 = {self.k2!r} (paper: K1 > K2)")
        if self.age_min > self.age_max:
            fail("age_min", f"must be <= age_max = {self.age_max!r}")
        if not self.age_min <= self.initial_age <= self.age_max:
            fail("initial_age", f"must be in [age_min, age_max] = [{self.age_min}, {self.age_max}]")
        for name in ("age_min", "age_max"):
            ls = self.k1 - getattr(self, name) * self.k2
            if not ls > 0.0:
                fail(name, f"gives a non-positive local step Ls = k1 - {name} * k2 = {ls!r}; "
                           f"need k1 - age * k2 > 0 for every allowed age")
        if not 0.0 <= self.pheromone_min <= 1.0:
            fail("pheromone_min", "must be in [0, 1]")
        if not self.pheromone_min <= self.pheromone_max <= 1.0:
            fail("pheromone_max", f"must be in [pheromone_min, 1] = [{self.pheromone_min!r}, 1]")
        if not self.pheromone_min <= self.initial_pheromone <= self.pheromone_max:
            fail("initial_pheromone",
                 f"must be in [pheromone_min, pheromone_max] = "
                 f"[{self.pheromone_min!r}, {self.pheromone_max!r}]")
        if self.init_retries < 0:
            fail("init_retries", "must be >= 0")
        if self.polish_evaluations < 0:
            fail("polish_evaluations", "must be >= 0 (0: no polish)")
        if not 0.0 < self.polish_step <= MAX_STEP:
            fail("polish_step", f"must be in (0, {MAX_STEP}]")
        if not 0.0 < self.polish_min_step < self.polish_step:
            fail("polish_min_step", f"must be in (0, polish_step) = (0, {self.polish_step!r})")

    @property
    def n_walk(self) -> int:
        """Number of solutions handled by crossover/random walk and mutation (paper: 6)."""
        return self.n_ants - self.n_superior - self.n_diffusion

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> ACAOptions:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown ACAOptions fields: {sorted(unknown)}")
        return cls(**d)
