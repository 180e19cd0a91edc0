"""`ehra nuio`: design the NUIO (rank test, LMIs) and compare with the paper."""
from __future__ import annotations


def add_parser(sub) -> None:
    nuio = sub.add_parser('nuio', help='design the NUIO (rank test, LMIs) and compare with the paper')
    nuio.add_argument('--json', action='store_true')
    nuio.set_defaults(func=run)


def run(args) -> int:
    from ..model.nuio_design import NuioDesignParameters, design_nuio, PAPER_Q

    design = design_nuio(NuioDesignParameters())
    if args.json:
        print(design.to_json())
        return 0
    import numpy as np

    np.set_printoptions(precision=4, suppress=True)
    report = design.report
    print(f'rank(CF) = {report["rank_CF"]}, rank(F) = {report["rank_F"]} (eq 18 holds)')
    print('N =\n', design.N, '\nM = I - N C =\n', design.M, '\nM F =\n', design.M @ design.F)
    paper = report['paper_lmi']
    print(f'\npaper LMI (22), kappa = {paper["kappa"]}: {paper["status"]} ({paper["solver"]})')
    print(f'  certificate: {paper["certificate"]}; v = {paper["null_vector_of_C"]}')
    lmi = report['output_error_lmi']
    print(f'\noutput-error LMI: {lmi["status"]} ({lmi["solver"]}), min eig margin {lmi["min_eig_decay_margin"]:.3g},'
          f' min eig P {lmi["min_eig_P"]:.3g}, observer poles {lmi["observer_poles_per_s"]} 1/s')
    print('P =\n', design.P, '\nL = C^+ K =\n', design.L)
    comparison = report['paper_comparison']
    print('\npaper L =\n', np.array(comparison['paper_L']),
          f'\nmax |L - L_paper| = {comparison["max_abs_L_difference"]:.2e}')
    print('paper Q =\n', PAPER_Q, f'\neigenvalues {comparison["paper_Q_eigenvalues"]}: '
          f'positive definite = {comparison["paper_Q_positive_definite"]}')
    return 0
