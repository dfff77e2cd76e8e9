"""Rerun in its own room: the sink that records a run, and everything it draws with.

One process, the sink, subscribes to every key of a run and logs what crossed the network into one
recording on the sim-tick timeline (docs/rerun.md). No other process talks to Rerun.

- `paths`: entity paths and timeline names
- `scene`: the scenario as plain data, colours, the static map and the SNR heat maps
- `geometry`: sensor frames -> world points (pure)
- `blueprint`: the one default blueprint
- `stats`: per-robot and fleet running totals (Tables 5 and 6 quantities)
- `columns`: rows buffered per entity and sent in columns
- `logger`: decoded messages -> archetypes (`VizLogger`)
- `recording`: the run's recording stream, its sinks, reading an .rrd back
- `viewer`: starting and stopping a Rerun viewer on 127.0.0.1
- `render`: PNGs of a recording through a headless viewer
- `sink`: the service (subscriptions, strict decode, the main loop)
- `cli`: its command line, `python -m scenarios.rerun_sink`
"""
