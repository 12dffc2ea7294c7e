"""Synthetic benchmark scenes: detailed actors, backgrounds from real footage, rendering, sequence writing."""
