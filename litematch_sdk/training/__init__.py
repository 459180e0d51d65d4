"""Training LiteMatch: the trainer, its DistributedDataParallel plumbing and the losses."""
