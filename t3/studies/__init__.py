"""Comparisons of T3 runs: `demo` (the demo's scratch vs pre-trained fine-tune), `transfer` (pre-trained vs scratch
on real GelSight presses, shared by bench/bench_transfer.py and the demo)."""
