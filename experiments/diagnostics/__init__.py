"""Diagnostics: probes of the encoder and the OT reward, the policy audit and validation sweeps.

None of these is part of a FISH run; each is its own `python -m experiments.diagnostics.<name>`.
"""
