"""Closed-loop simulation over any plant: the loop, events, references and recording."""
