"""Parity references: independent numpy forwards and checks of the built graphs."""
