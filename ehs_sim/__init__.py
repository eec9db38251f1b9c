"""EHPS simulator package: plant, scenarios, noise, offline engine, reports and the ``ehs`` CLI."""
