"""NUIO design (paper eqs 10-22): structure matrices, rank test, decoupling and the LMI.

System (8) written as x' = xi(x, u) + F psi, y = C x with x = [q, q_dot, A P_L / J, f_s],
psi = [d, f_a, zeta] and C = [[1,0,0,1],[0,1,0,0],[0,0,1,0]].

What the LMI can and cannot do here (measured, see ``design_nuio`` and the tests):

* rank(CF) = rank(F) = 3 (eq 18) holds, N2 = I - CF (CF)^+ = 0, so J_N drops out and
  N = N1 = F (CF)^+, M = I - N C = [[1,0,0,0],[0,0,0,0],[0,0,0,0],[-1,0,0,0]], M F = 0.
* The paper's LMI (21)/(22) is infeasible for every kappa > 0: C has the null vector
  v = [1, 0, 0, -1] (an angle offset is indistinguishable from an opposite sensor-fault
  offset), so v' (Q L C + (L C)' Q) v = 0 for any Q, L while v' (kappa Q M M' Q + kappa I) v
  > 0.  No L makes the error dynamics asymptotically stable along v: that mode is an
  integrator.  The printed Q of the paper is not positive definite either
  (``PAPER_Q``: eigenvalue -0.05), consistent with this.
* Kappa: only M xi enters the error dynamics (16); M passes xi_1 = x2 alone, whose
  Lipschitz constant w.r.t. x is 1, so we use kappa = 1 (||M(xi - xi_hat)|| = sqrt(2)|x2~|).
* What is solvable, and what we solve: the output error y~ = C x~ obeys
  y~' = -C L y~ + C M (xi - xi_hat), and C M = 0 exactly, so it is linear.  We solve the
  Lyapunov LMI  P >= I,  P K + K' P >= 2 mu P + eps I  (Y = P K as the variable, minimal
  ||Y||_F), i.e. V = y~' P y~ decays at rate >= 2 mu, and set L = C^+ K.  The remaining
  mode v obeys (x~1 - x~4)' = 2 x~2: bounded, converging to a constant once y~ -> 0.
  The paper's printed L equals C^+ (0.5586 I) exactly, i.e. mu = 0.5586 1/s, which is
  our default decay rate, so ``compare_with_paper`` checks the structure of the solution
  (not an independent reproduction of the paper's number).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .parameters import info, validate

F_MATRIX = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
C_MATRIX = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
PAPER_Q = np.array([[17.0351, 0, 0, 17.0876], [0, 34.1227, 0, 0], [0, 0, 34.1227, 0], [17.0876, 0, 0, 17.0351]])
PAPER_L = np.array([[0.2793, 0, 0], [0, 0.5586, 0], [0, 0, 0.5586], [0.2793, 0, 0]])


class ObserverDesignError(RuntimeError):
    """The observer cannot be designed (rank condition fails, or the LMI is infeasible)."""


@dataclass(frozen=True)
class NuioDesignParameters:
    lipschitz_constant: float = info(1.0, 'kappa of the xi components M passes (eq 12)', 0.0, exclusive_minimum=True)
    output_error_decay_rate_per_s: float = info(0.5586, 'mu: guaranteed decay rate of C x~ [1/s]', 0.0, 1.0e4,
                                                exclusive_minimum=True)
    lmi_margin: float = info(1.0e-6, 'epsilon margin that makes strict LMIs non-strict', 0.0, 1.0,
                             exclusive_minimum=True)

    def __post_init__(self):
        validate(self)


@dataclass
class NuioDesign:
    """Result of the design: gains and the solver's report."""

    F: np.ndarray
    C: np.ndarray
    N1: np.ndarray
    N2: np.ndarray
    N: np.ndarray
    M: np.ndarray
    L: np.ndarray
    P: np.ndarray            # Lyapunov matrix of the output error
    report: dict             # solver, status, margins, paper comparison

    def to_json(self) -> str:
        arrays = {k: getattr(self, k).tolist() for k in ('F', 'C', 'N1', 'N2', 'N', 'M', 'L', 'P')}
        return json.dumps({'arrays': arrays, 'report': self.report}, indent=1)

    @classmethod
    def from_json(cls, text: str) -> 'NuioDesign':
        data = json.loads(text)
        return cls(**{k: np.array(v) for k, v in data['arrays'].items()}, report=data['report'])


def pseudo_inverse(a: np.ndarray) -> np.ndarray:
    """(A' A)^-1 A' of eq 20 (A of full column rank)."""
    return np.linalg.solve(a.T @ a, a.T)


def decoupling_matrices(F: np.ndarray = F_MATRIX, C: np.ndarray = C_MATRIX):
    """Rank test (18) and N1, N2, N, M of eqs (15), (19), (20) with J_N = 0."""
    cf = C @ F
    rank_cf, rank_f = np.linalg.matrix_rank(cf), np.linalg.matrix_rank(F)
    if rank_cf != rank_f:
        raise ObserverDesignError(f'rank condition (18) fails: rank(CF) = {rank_cf} != rank(F) = {rank_f}; '
                                  'the unknown inputs cannot be decoupled')
    cf_pinv = pseudo_inverse(cf)
    n1 = F @ cf_pinv
    n2 = np.eye(C.shape[0]) - cf @ cf_pinv
    if np.abs(n2).max() > 1e-12:
        raise ObserverDesignError('N2 != 0: J_N would have to be designed in the LMI, which is not implemented')
    n = n1
    m = np.eye(F.shape[0]) - n @ C
    if np.abs(m @ F).max() > 1e-12:
        raise ObserverDesignError('M F != 0 after decoupling (numerical failure)')
    return n1, n2, n, m


def paper_lmi_status(M: np.ndarray, C: np.ndarray, kappa: float, margin: float) -> dict:
    """Try the paper's LMI (22) in Q and Y = Q L; return cvxpy's verdict and a certificate."""
    import cvxpy as cp

    n, p = C.shape[1], C.shape[0]
    q = cp.Variable((n, n), symmetric=True)
    y = cp.Variable((n, p))
    top_left = -(y @ C) - (y @ C).T + kappa * np.eye(n)
    off = np.sqrt(kappa) * (q @ M)
    block = cp.bmat([[top_left, off], [off.T, -np.eye(n)]])
    block = 0.5 * (block + block.T)  # explicit symmetrization
    constraints = [q >> margin * np.eye(n), block << -margin * np.eye(2 * n)]
    problem = cp.Problem(cp.Minimize(0), constraints)
    problem.solve(solver=_solver())
    null = np.linalg.svd(C)[2][-1]
    return {
        'status': problem.status,
        'solver': _solver(),
        'kappa': kappa,
        'null_vector_of_C': null.round(12).tolist(),
        'certificate': 'for v in null(C): v^T(-QLC - (LC)^T Q + kappa QMM^TQ + kappa I)v '
                       f'= kappa(|M^T Q v|^2 + |v|^2) >= kappa |v|^2 = {kappa:g} > 0 for every Q, L',
    }


def _solver() -> str:
    import cvxpy as cp

    return 'CLARABEL' if 'CLARABEL' in cp.installed_solvers() else 'SCS'


def solve_output_error_lmi(C: np.ndarray, M: np.ndarray, params: NuioDesignParameters):
    """Lyapunov LMI for y~' = -K y~ (C M = 0): P >= I, PK + K'P - 2 mu P >= eps I."""
    import cvxpy as cp

    cm = C @ M
    if np.abs(cm).max() > 1e-12:
        raise ObserverDesignError('C M != 0: the output error is not decoupled from the nonlinearity')
    p = C.shape[0]
    mu, eps = params.output_error_decay_rate_per_s, params.lmi_margin
    lyap = cp.Variable((p, p), symmetric=True)
    y = cp.Variable((p, p))
    decay = y + y.T - 2.0 * mu * lyap
    decay = 0.5 * (decay + decay.T)
    constraints = [lyap >> np.eye(p), decay >> eps * np.eye(p)]
    problem = cp.Problem(cp.Minimize(cp.norm(y, 'fro')), constraints)
    problem.solve(solver=_solver())
    if problem.status not in ('optimal', 'optimal_inaccurate') or y.value is None:
        raise ObserverDesignError(f'output-error LMI infeasible: status {problem.status}')
    lyap_v, y_v = lyap.value, y.value
    k = np.linalg.solve(lyap_v, y_v)
    residual = lyap_v @ k + k.T @ lyap_v - 2.0 * mu * lyap_v
    margin = float(np.linalg.eigvalsh(0.5 * (residual + residual.T)).min())
    p_min = float(np.linalg.eigvalsh(lyap_v).min())
    if margin <= 0.0 or p_min <= 0.0:
        raise ObserverDesignError(f'LMI solution fails its check: min eig(PK + K^TP - 2 mu P) = {margin:.3g}, '
                                  f'min eig(P) = {p_min:.3g}')
    return lyap_v, k, {'status': problem.status, 'solver': _solver(), 'min_eig_decay_margin': margin,
                       'min_eig_P': p_min, 'observer_poles_per_s': sorted(
                           (-np.linalg.eigvals(k)).real.round(9).tolist())}


def design_nuio(params: NuioDesignParameters = NuioDesignParameters(),
                F: np.ndarray = F_MATRIX, C: np.ndarray = C_MATRIX, check_paper_lmi: bool = True) -> NuioDesign:
    """Full design with the report; raises ObserverDesignError on any failure."""
    n1, n2, n, m = decoupling_matrices(F, C)
    report = {'rank_CF': int(np.linalg.matrix_rank(C @ F)), 'rank_F': int(np.linalg.matrix_rank(F)),
              'kappa': params.lipschitz_constant}
    if check_paper_lmi:
        report['paper_lmi'] = paper_lmi_status(m, C, params.lipschitz_constant, params.lmi_margin)
    lyap, k, lmi_report = solve_output_error_lmi(C, m, params)
    report['output_error_lmi'] = lmi_report
    c_pinv = C.T @ np.linalg.inv(C @ C.T)
    gain = c_pinv @ k
    report['paper_comparison'] = compare_with_paper(gain)
    return NuioDesign(F, C, n1, n2, n, m, gain, lyap, report)


def compare_with_paper(gain: np.ndarray) -> dict:
    q_eigs = np.linalg.eigvalsh(PAPER_Q)
    return {'paper_L': PAPER_L.tolist(), 'our_L': gain.round(6).tolist(),
            'max_abs_L_difference': float(np.abs(gain - PAPER_L).max()),
            'paper_Q_eigenvalues': q_eigs.round(4).tolist(),
            'paper_Q_positive_definite': bool(q_eigs.min() > 0)}


def cache_dir() -> Path:
    return Path(os.environ.get('EHRA_CACHE_DIR', Path.home() / '.cache' / 'ehra_ros'))


def cached_design(params: NuioDesignParameters = NuioDesignParameters()) -> NuioDesign:
    """The design for ``params``, solved once and then read from the cache directory."""
    key = hashlib.sha256(json.dumps({'params': asdict(params), 'F': F_MATRIX.tolist(), 'C': C_MATRIX.tolist(),
                                     'version': 1}, sort_keys=True).encode()).hexdigest()[:16]
    path = cache_dir() / f'nuio_design_{key}.json'
    if path.exists():
        try:
            return NuioDesign.from_json(path.read_text())
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry is re-solved below
    design = design_nuio(params)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f'.tmp{os.getpid()}')
    tmp.write_text(design.to_json())
    os.replace(tmp, path)  # atomic: parallel runs never read a half-written file
    return design

