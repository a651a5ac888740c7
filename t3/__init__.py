"""T3: Transferable Tactile Transformers (per-sensor encoders, shared trunk, per-task decoders)."""
