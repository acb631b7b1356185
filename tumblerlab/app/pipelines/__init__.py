"""Pipelines that join the wings through their public faces; none imports the CLI.

- :mod:`~tumblerlab.app.pipelines.demo` -- ``tumbler demo``: track the samples, simulate, compare;
- :mod:`~tumblerlab.app.pipelines.timestep_study` -- ``tumbler study sim``: error against run time;
- :mod:`~tumblerlab.app.pipelines.batch` -- ``tumbler batch``: many jobs, local or on Dask.
"""
