"""Workflows that use all three packages through their public entry points.

- :mod:`tumblerlab.workflows.demo`: ``tumbler demo``, the whole validation on the samples.
"""
