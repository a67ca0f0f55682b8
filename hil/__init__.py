"""Hardware-in-the-loop harness: the rig emulator and the gateway composed in one process.

The one place that imports both :mod:`plant` and :mod:`gateway`; each of them knows the
other only through the bus and the DBC.
"""
