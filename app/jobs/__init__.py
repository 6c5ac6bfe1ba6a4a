"""Background jobs above the services: the worker, the recalibration scheduler and the
estimation task (README, "Jobs, workers and the scheduler"); the queue they share is
``app.db.queue``."""
