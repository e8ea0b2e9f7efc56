"""The pure control core: the paper's mathematics, no I/O (neither zenoh nor pybullet).

    barriers.py     h_s, h_c, their gradients and time derivatives, class-K terms, exact culling
    laws.py         the reconnection laws (adaptive PT-CBF, PT-CBF, FT-CBF): Tp, mu(t), deadlines
    unicycle.py     the near-identity projection, wheel limits, exact team kinematics
    reach.py        how far apart a union edge can be at its trigger: |h_max|, hence Tp_max
    scheduler.py    the spatio-temporal trigger and the edge life cycle per window
    qp.py           build_qp -> QPProblem, Solver / solve -> QPSolution (PIQP)
    rows.py         every row of the QP, written once (Geometry, a builder per kind, shares, the fallback)
    controller.py   Controller.step: one tick of the joint QP for the whole team
    patrol.py       the nominal patrol task
    feasibility.py  `distrecon validate`: Tp_max, t_max_trigger, row feasibility
    advisor.py      `distrecon tune`: c, rho, alpha, m for the shortest guaranteed deadline
    local.py        one robot's own safety QP (the local safety layer)
    checks.py       the physics checks of a world (starts, discrete-time invariance)
"""
