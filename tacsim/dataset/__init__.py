"""FoTa-format datasets: the shard writer and readers, `tacsim generate`, `tacsim check`, `tacsim flat-filter`."""
