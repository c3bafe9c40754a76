"""Experiments at scale: sweep grids of `minarm train` runs, their results and reports.

`sweep_config` reads a TOML grid into runs, `sweep` runs them on a process pool or Ray,
`results` reads the run folders back into one row per run and median / IQR per grid cell,
and `report` draws the figures and the HTML page. Everything here drives `minarm train`
and reads run folders; nothing here trains or simulates by itself.
"""
