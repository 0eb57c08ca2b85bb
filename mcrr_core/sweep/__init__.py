"""`mcrr sweep SWEEP.toml`: a grid of training runs (variants x seeds x `--set` fields), each
trial an ordinary resumable run folder DIR/<sweep>/<trial>, run as Ray tasks.

    sweep_file.py   the sweep file, its trials and their names (no Ray)
    trial.py        one trial in one process: fresh start or resume, train to the budget (no Ray)
    status.py       `mcrr sweep --status DIR`: each trial's steps, last evaluation, state (no Ray)
    ray_runner.py   the Ray driver: one task per trial, retried when its worker dies
"""
