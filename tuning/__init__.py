"""fbpress offline engineering tools: excitation, ARX identification, GA tuning, fuzzy tables.

May import ``runtime`` and ``hil_sim``; nothing imports this package.
"""
