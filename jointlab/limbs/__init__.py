"""Limbs: several joints as one chain (the shipped models are in ``jointlab.limbs.models``)."""
