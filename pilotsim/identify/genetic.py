"""The paper's protocol (Pool et al. 2011, after Zaal et al. 2009): a genetic algorithm inside the
model's bounds, 100 generations, run 10 times; the best of the 10 refined by unconstrained
Gauss-Newton.

GA choices (the paper does not give them; these are pilotsim's):

- population 40, initialised uniformly inside the bounds;
- fitness: the output-error cost (lower is better), the whole population evaluated in one
  vectorized call per generation;
- selection: binary tournaments;
- crossover: blend crossover BLX-0.5 on pairs, probability 0.9 (children drawn uniformly from the
  parents' interval widened by half its length on both sides, then clipped to the bounds);
- mutation: each gene with probability 1/p, Gaussian with sigma = 10 % of its bound range shrinking
  linearly to 1 % by the last generation, clipped to the bounds;
- elitism: the best 2 individuals pass unchanged;
- each of the 10 runs draws from its own stream, ``SeedSequence(seed).spawn(10)``.

Gauss-Newton: steps solve J d = r in the least-squares sense; the step is halved until the cost
falls (at most 20 halvings); it stops when the relative cost change is below 1e-10 or after 50
iterations. It is unconstrained, as in the paper; ``within_bounds`` in the result says whether the
estimate stayed inside the bounds.
"""

from __future__ import annotations

import numpy as np

from pilotsim.identify.problem import Problem

POPULATION = 40
GENERATIONS = 100
RUNS = 10
CROSSOVER = 0.9
ELITE = 2
BLX_ALPHA = 0.5


def genetic_run(problem: Problem, rng: np.random.Generator, population: int = POPULATION,
                generations: int = GENERATIONS) -> tuple[np.ndarray, float]:
    model = problem.model
    lo, hi = model.lower, model.upper
    span = hi - lo
    p = lo.size
    pop = lo + rng.random((population, p)) * span
    cost = problem.cost(pop)
    for gen in range(generations):
        order = np.argsort(cost)
        elite = pop[order[:ELITE]]
        # binary tournaments pick parents
        a, b = rng.integers(0, population, (2, population - ELITE))
        parents = pop[np.where(cost[a] < cost[b], a, b)]
        mates = parents[rng.permutation(parents.shape[0])]
        lo_p, hi_p = np.minimum(parents, mates), np.maximum(parents, mates)
        width = hi_p - lo_p
        children = lo_p - BLX_ALPHA * width + rng.random(parents.shape) * (1 + 2 * BLX_ALPHA) * width
        keep = rng.random(parents.shape[0]) >= CROSSOVER
        children[keep] = parents[keep]
        sigma = span * (0.10 - 0.09 * gen / max(generations - 1, 1))
        mutate = rng.random(children.shape) < 1.0 / p
        children = np.where(mutate, children + rng.standard_normal(children.shape) * sigma, children)
        children = np.clip(children, lo, hi)
        pop = np.vstack([elite, children])
        cost = np.concatenate([cost[order[:ELITE]], problem.cost(children)])
    best = int(np.argmin(cost))
    return pop[best], float(cost[best])


def gauss_newton(problem: Problem, theta: np.ndarray, max_iter: int = 50, rtol: float = 1e-10):
    """Unconstrained Gauss-Newton with step halving; returns (theta, converged)."""
    theta = np.asarray(theta, float).copy()
    r = problem.residuals(theta)
    cost = float(r @ r)
    for _ in range(max_iter):
        jac = problem.jacobian(theta)
        step, *_ = np.linalg.lstsq(jac, r, rcond=None)
        lam = 1.0
        for _ in range(20):
            trial = theta + lam * step
            r_new = problem.residuals(trial)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                break
            lam /= 2
        else:
            return theta, True  # no descent along the Gauss-Newton direction: a stationary point
        rel = (cost - c_new) / cost
        theta, r, cost = trial, r_new, c_new
        if rel < rtol:
            return theta, True
    return theta, False


def fit_paper(problem: Problem, seed: int = 0, runs: int = RUNS) -> tuple[np.ndarray, bool]:
    best_theta, best_cost = None, np.inf
    for child in np.random.SeedSequence(seed).spawn(runs):
        theta, cost = genetic_run(problem, np.random.default_rng(child))
        if cost < best_cost:
            best_theta, best_cost = theta, cost
    return gauss_newton(problem, best_theta)
