"""Actuation: servo boards over serial at 50 Hz, safe by construction."""
