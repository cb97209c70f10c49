"""The experiment station ``kobot-arena`` (docs/arena.md): laptop side only, never a robot dependency.

- :mod:`tools.arena.sources`: pose sources by URL (NatNet, overhead camera, replay);
- :mod:`tools.arena.station`: the core state (poses, NAS series, steady state, robots, events)
  and its observers;
- :mod:`tools.arena.steady`: the steady-state rule and its offline check;
- :mod:`tools.arena.fleetlink`: STATUS / START / STOP over the signed link, under a run lease;
- :mod:`tools.arena.run`: the run itself; :mod:`tools.arena.record`: the run folder;
- :mod:`tools.arena.calibrate`: the tracker -> arena transform; :mod:`tools.arena.cli`: the command;
- :mod:`tools.arena.web` and :mod:`tools.arena.tui`: the live views (browser, terminal; the `arena` extra).
"""
