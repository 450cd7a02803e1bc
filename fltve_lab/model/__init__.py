"""The robot and its task: f(q) and J(q), the paths l_d(t), the joint bands q^± (layers 2, 3), the
tasks A q̇ = B (layer 4), disturbances, URDF checks, and W, W⁺ν of (9) and the step (18), (19) as
printed (:mod:`fltve_lab.model.literal`, the reference of the tests)."""
