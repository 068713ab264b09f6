"""System identification: from a rig's log to a calibrated plant (``pneuarm identify``).

One topic per module, in the order data flows:

- ``program``: the excitation program (clamped valve steps, free ramps, runs, a chirp, the
  held-out block) and its replayable schedule;
- ``target``: which cylinder is identified (the testbed's, or a robot's, a cylinder at a
  time), its known values, its load and where its keys go;
- ``rig``: the program run on a simulated plant, logged as a rig logs it (the experiment);
- ``logfile``: the log's columns and units, reading, writing and checking it;
- ``replay``: the logged phases simulated with candidate parameters (pneuarm's compiled
  pneumatics; the piston clamped, driven or free);
- ``fit``: parameters, stages of ``scipy.optimize.least_squares``, uncertainties;
- ``forcebalance``: the friction's first estimate from eq. 9's force balance;
- ``flowmap``: each clamped step's own flow area (the map over the spool range);
- ``estimate``: the whole identification of one log;
- ``report``: params.toml, report.json, plots; ``command``: ``pneuarm identify``.

Its validation on hidden parameter sets, which runs the experiments on the identified plants,
is a study: ``python -m pneuarm.study.recovery``.

docs/identification.md is the user's guide.
"""
