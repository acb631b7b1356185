"""The roof: what joins the wings.

- :mod:`tumblerlab.app.pipelines` -- work that uses two or three wings through their
  public faces (the demo, the time-step study, batch runs, the paper validation and
  the cross-validation against peer engines);
- :mod:`tumblerlab.app.cli` -- the ``tumbler`` command line, one module per subcommand.

No wing (:mod:`tracking`, :mod:`sim`, :mod:`compare`) and nothing in the contract
(:mod:`tumblerlab` outside ``app``) imports this package.
"""
