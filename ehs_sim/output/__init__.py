"""Files a run leaves: the run writers (atomic files, metrics, CSV) and the plots (matplotlib)."""
