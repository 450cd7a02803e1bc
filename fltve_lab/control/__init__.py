"""The controllers: FLTVE (18) and conventional (19) around the compiled step they own, and
QP-based IK on pink (:mod:`fltve_lab.control.qp_ik`) stepped by the same multistep update."""
