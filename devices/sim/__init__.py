"""Simulated worlds, subjects and the simulated drivers that read from them."""
