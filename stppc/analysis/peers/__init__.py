"""Peers of the engine for the benchmark: the same closed loop written in another framework,
the way its users would write it, timed beside the engine in one ``make bench`` run.

A peer is a measuring stick, not a model: no table, figure or verdict of the reproduction
uses one, and each is checked against the engine (``tests/test_peers.py``). Its framework is
an optional extra (``pip install -e '.[peers]'``); without it the bench says so and skips the
peer's rows.
"""

__all__ = ["jax_loop"]
