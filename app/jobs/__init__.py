"""Background jobs above the services: the worker, the recalibration scheduler and the
estimation task (docs/operations.md, "Background jobs, workers and the scheduler"); the
queue they share is ``app.db.queue``."""
