"""cellmig-axisym: the axisymmetric reduction (a circular island as a 1D radial problem)."""
