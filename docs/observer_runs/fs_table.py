"""The breakaway-level table of docs/observer.md: run with .venv/bin/python from the repo."""

from __future__ import annotations

from furuta_core.identify import (
    excitation_overrides,
    identify,
    simulate_recorded,
    trajectory_arrays,
)

CASES = [('default (stiction, Fc 0.21, Fs 0.25)', {}),
         ('Coulomb, Fc = Fs = 0.21', {'friction.law': 'coulomb', 'friction.fs_pos': 0.21,
                                      'friction.fs_neg': 0.21})]

for amp in (0.5, 0.0):
    for label, sim in CASES:
        for seed in (0, 1, 2):
            over = {**excitation_overrides(amp, 0.1), 'simulator': {'seed': seed, **sim}}
            r = identify(**trajectory_arrays(simulate_recorded(30.0, over)))
            s = r.settings
            print(f'| {amp:g} V | {label} | {seed} | {r.fc:.4f} | '
                  f'{s["fs_breakaway_level"]:.4f} | {s["fs_breakaway_ci95_low"]:.4f} ... '
                  f'{s["fs_breakaway_ci95_high"]:.4f} | {r.stuck_stretches} | {r.fs:.4f} |',
                  flush=True)
