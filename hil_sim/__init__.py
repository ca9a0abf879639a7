"""fbpress soft-PLC: an S7-1200 emulation driven by a physical model of the press.

May import ``runtime`` (the contract it serves); never imports ``tuning``.
"""
