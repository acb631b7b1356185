"""Pipelines that join the wings through their public faces; none imports the CLI.

- :mod:`~tumblerlab.app.pipelines.demo` -- ``tumbler demo``: track the samples, simulate, compare;
- :mod:`~tumblerlab.app.pipelines.timestep_study` -- ``tumbler study sim``: error against run time;
- :mod:`~tumblerlab.app.pipelines.batch` -- ``tumbler batch``: many jobs, local or on Dask;
- :mod:`~tumblerlab.app.pipelines.validation` -- ``bench/validate_paper.py``: the paper's findings;
- :mod:`~tumblerlab.app.pipelines.crossval` -- ``bench/crossval_liggghts.py``: against LIGGGHTS.
"""
