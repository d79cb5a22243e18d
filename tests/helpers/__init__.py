"""Shared test helpers: import as ``from helpers.NAME import ...``."""
