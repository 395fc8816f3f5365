"""Published results: dated records of runs and benchmarks, and the pages made from them.

- `records`: one dated JSON per benchmark (`--record DIR`), the bench/README.md table;
- `publish`: docs/results.md (and the README's headline) from the experiment records.

It sits on top: it reads lasp.experiment's tables and lasp.launch's provenance, and
nothing below imports it.
"""
