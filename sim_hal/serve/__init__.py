"""``kobot-sim serve``: one simulated arena that real robot processes join (docs/world-protocol.md).

- :mod:`sim_hal.serve.wire`: the versioned wire format, shared by both ends;
- :mod:`sim_hal.serve.server`: the world server (its loop, stepping, joins and leaves);
- :mod:`sim_hal.serve.slots`: slots, the observer hook's view, the rules a join must meet;
- :mod:`sim_hal.serve.connection`: one robot's connection on the server side (never blocks);
- :mod:`sim_hal.serve.client`: a robot's end (the sim backend's ``hal.sim.world``, ``kobot-hil --world``);
- :mod:`sim_hal.serve.backend`: the sim backend joined to a world;
- :mod:`sim_hal.serve.cli`: the ``kobot-sim serve`` command line and its outputs;
- :mod:`sim_hal.serve.mocap`: the NatNet output's pacing.
"""
