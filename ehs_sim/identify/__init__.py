"""Grey-box identification of the EHPS from recorded runs (``ehs identify``, issue 30)."""
