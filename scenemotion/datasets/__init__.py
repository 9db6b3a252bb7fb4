"""Inputs to learn from and to work on: procedural furnished rooms, furniture libraries, motion corpora."""
