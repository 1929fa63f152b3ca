"""The original simulator: the ``.osim`` model read and evaluated in numpy (``osim``), its
conversion to the MJCF (``convert``), OpenSim 4.6 running it (``reference``) and the fidelity
report that compares the two (``fidelity``)."""
