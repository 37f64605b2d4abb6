"""Experiments: the closed-loop runner and its metrics, the comparison report and its
figures, the synchronised swarm pass and collision avoidance.

Imports :mod:`agiletrack.control`, :mod:`agiletrack.reference` and :mod:`agiletrack.core`."""
