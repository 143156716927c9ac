"""Harness layer: the editable coordination policy between the reasoner and the VLA.

Nothing in this package imports JAX: harness code runs at decision boundaries, in Python, often in a
sandboxed worker process.
"""
