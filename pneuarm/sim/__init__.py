"""Closed-loop simulation over any plant: the loop, events and recording."""
