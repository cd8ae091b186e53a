"""`cellmig fit`: weighted least squares of config parameters against observations, with
gradients from the discrete model's forward (tangent-linear) sensitivities.

    parameters.py   the free parameters: registered Params with a unit, bounds, scaling
    data.py         the observations CSV (history.csv columns, units in the header)
    observables.py  the fitted quantities of a state and their derivatives along a direction
    sensitivity.py  one model run with the sensitivities of the observations (serial loop
                    over steps; one extra back-substitution per parameter per step)
    fitting.py      the optimiser (scipy least_squares, trust-region reflective), covariance,
                    fit.json, the figure and the best run's folder

docs/fitting.md explains the choices.
"""
