"""Whole simulated missions and experiments: the in-process harness hosting the real ground
station, Table I and the search experiment, single-aircraft flights, reports and plots."""
