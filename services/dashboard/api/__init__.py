"""The dashboard's HTTP API: one router per resource under ``routes/``."""
