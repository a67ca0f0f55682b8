"""Versioned, source-marked parameter files, shared by the plant and the gateway.

The plant reads its physics from them and the gateway its nominal calibration; neither
imports the other, and both read their files through :mod:`clutch_gateway.calib.parameters`.
"""
