"""The simulation engine: state layout, compiled kernel, RK4 and solve_ivp fronts, preflight and progress bars."""

__all__ = ['kernel', 'layout', 'preflight', 'progress', 'simulate']
