"""dtp_pysim: a Python simulator peer that swaps in for `dtp sim`.

Modules, mirroring the Rust crates:

* :mod:`dtp_pysim.keys`   -- key expressions, from ``components/interfaces/protocol.json``
* :mod:`dtp_pysim.codec`  -- the JSON codec, driven by the JSON Schemas of that protocol file
* :mod:`dtp_pysim.sim`    -- the transport-free simulator core on Pinocchio (``components/sim``)
* :mod:`dtp_pysim.params` -- the peers' parameter file, sections the sim uses (``components/params/src/lib.rs``)
* :mod:`dtp_pysim.peer`   -- the zenoh peer shell (``components/peer/src/sim.rs``); ``python -m dtp_pysim``
* :mod:`dtp_pysim.harness` -- runs ``dtp up`` with either simulator, for the swap-in tests
"""

__all__ = ["keys", "codec", "sim", "params", "peer"]
