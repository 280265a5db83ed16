"""dtp_pysim: a Python simulator peer that swaps in for `dtp sim`.

Modules, mirroring the Rust crates:

* :mod:`dtp_pysim.keys`   -- key expressions (``components/interfaces/src/keys.rs``)
* :mod:`dtp_pysim.codec`  -- the JSON codec with its schema version (``codec.rs``)
* :mod:`dtp_pysim.sim`    -- the transport-free simulator core on Pinocchio (``components/sim``)
* :mod:`dtp_pysim.params` -- the peers' parameter file, sections the sim uses (``peer/params.rs``)
* :mod:`dtp_pysim.peer`   -- the zenoh peer shell (``peer/sim.rs``); ``python -m dtp_pysim``
"""

__all__ = ["keys", "codec", "sim", "params", "peer"]
