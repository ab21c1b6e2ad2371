#!/usr/bin/env python3
"""
Write config/foxglove_layout.json: a Foxglove layout of the paper's Figs. 7-11 for a recording.

Usage: tools/make_foxglove_layout.py [--params config/default.yaml] [--out FILE] [--check]

The limit lines (reference lines of the plots) are the limits of the params file, so that a
layout made for other stage limits shows those. --check exits 1 if FILE differs from what the
params give (the test suite runs the same comparison). Open it in Foxglove with Layouts ->
Import from file, then open the run's .mcap file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'dualstage_common'))

from dualstage_common.params import load_params_yaml  # noqa: E402

NS = '/dualstage'
STATE, REF, COARSE_REF = f'{NS}/state', f'{NS}/ref', f'{NS}/coarse_ref'
COARSE_CMD, FINE_CMD, EVENTS = f'{NS}/coarse_cmd', f'{NS}/fine_cmd', f'{NS}/events'
ARRIVALS = f'{NS}/arrivals'
COLORS = {'ref': '#1f77b4', 'ys_bar': '#ff7f0e', 'coarse': '#2ca02c', 'beam': '#d62728',
          'fine': '#9467bd', 'limit': '#7f7f7f'}


def series(path: str, label: str, color: str | None = None) -> dict[str, Any]:
    """Return one plotted message path (timestamp: the log time, the sample's sim time)."""
    out: dict[str, Any] = {'value': path, 'enabled': True, 'timestampMethod': 'receiveTime',
                           'label': label}
    if color:
        out['color'] = color
    return out


def limit_lines(value: float, label: str) -> list[dict[str, Any]]:
    """Return +-value as reference lines (a numeric path is a horizontal line in Foxglove)."""
    return [series(repr(float(v)), f'{sign}{label}', COLORS['limit'])
            for v, sign in ((value, '+'), (-value, '-'))]


def plot(title: str, paths: list[dict[str, Any]], x_path: str | None = None) -> dict[str, Any]:
    """Return a Plot panel config: against time, or (x_path) one field against another."""
    config: dict[str, Any] = {
        'title': title, 'paths': paths, 'showLegend': True, 'legendDisplay': 'floating',
        'showPlotValuesInLegend': False, 'showXAxisLabels': True, 'showYAxisLabels': True,
        'isSynced': x_path is None, 'xAxisVal': 'timestamp' if x_path is None else 'custom',
        'sidebarDimension': 240,
    }
    if x_path is not None:
        config['xAxisPath'] = {'value': x_path, 'enabled': True}
    return config


def split(direction: str, first: Any, second: Any, percent: float = 50.0) -> dict[str, Any]:
    """Return a mosaic node holding two panels (or nodes) side by side or stacked."""
    return {'direction': direction, 'first': first, 'second': second,
            'splitPercentage': percent}


def column(*items: Any) -> Any:
    """Stack items top to bottom in equal parts."""
    if len(items) == 1:
        return items[0]
    return split('column', items[0], column(*items[1:]), 100.0 / len(items))


def build_layout(flat: dict[str, Any]) -> dict[str, Any]:
    """Return the layout for the limits of a flattened params file."""
    def limit(key: str, axis: str) -> float:
        return float(flat[f'{key.split(".")[0]}.{axis}.{key.split(".")[1]}'])

    panels: dict[str, dict[str, Any]] = {}
    tabs: list[dict[str, Any]] = []

    def add(panel_id: str, config: dict[str, Any]) -> str:
        panels[panel_id] = config
        return panel_id

    # Fig. 7: the XY path of the coarse stage and of the beam (targets: where the beam rests)
    xy = split('row',
               add('Plot!xy_coarse', plot('Fig. 7: coarse stage XY path [m]', [
                   series(f'{STATE}.coarse_pos_y_m', 'coarse y_s', COLORS['coarse'])],
                   x_path=f'{STATE}.coarse_pos_x_m')),
               add('Plot!xy_beam', plot('Fig. 7: beam XY path y_s + y_f [m]', [
                   series(f'{STATE}.beam_y_m', 'beam', COLORS['beam'])],
                   x_path=f'{STATE}.beam_x_m')))
    tabs.append({'title': 'Fig. 7 XY path', 'layout': xy})

    # Figs. 8-9: ref, ys_bar and the coarse position per axis
    tracking = []
    for i, axis in enumerate('xy'):
        tracking.append(add(f'Plot!tracking_{axis}', plot(
            f'Fig. {8 + i}: ref, ys_bar(k+1) and coarse y_s, {axis.upper()} [m]', [
                series(f'{REF}.position_m[{i}]', 'ref', COLORS['ref']),
                series(f'{COARSE_REF}.ys_bar_{axis}_m[0]', 'ys_bar(k+1)', COLORS['ys_bar']),
                series(f'{STATE}.coarse_pos_{axis}_m', 'coarse y_s', COLORS['coarse']),
                series(f'{STATE}.beam_{axis}_m', 'beam y_s + y_f', COLORS['beam']),
            ])))
    tabs.append({'title': 'Figs. 8-9 tracking', 'layout': column(*tracking)})

    # the fine stage: its stroke (y_f follows ref - y_s, eq. 1) and speed against the limits
    fine = []
    for axis in 'xy':
        fine.append(add(f'Plot!fine_stroke_{axis}', plot(
            f'Fine stroke y_f, {axis.upper()} [m] (limit d_max,f)', [
                series(f'{STATE}.fine_pos_{axis}_m', 'fine y_f', COLORS['fine']),
                series(f'{FINE_CMD}.u_{axis}_m', 'fine input u_f', COLORS['ref']),
                *limit_lines(limit('fine.stroke_m', axis), 'd_max,f')])))
    for axis in 'xy':
        fine.append(add(f'Plot!fine_speed_{axis}', plot(
            f'Fine speed, {axis.upper()} [m/s] (limit v_max,f)', [
                series(f'{STATE}.fine_vel_{axis}_mps', 'fine velocity', COLORS['fine']),
                *limit_lines(limit('fine.v_max_mps', axis), 'v_max,f')])))
    tabs.append({'title': 'Fine stroke', 'layout': split(
        'row', column(fine[0], fine[2]), column(fine[1], fine[3]))})

    # Figs. 10-11: coarse position, velocity and torque against their limits (5a, 5b)
    coarse_cols = []
    for i, axis in enumerate('xy'):
        coarse_cols.append(column(
            add(f'Plot!coarse_pos_{axis}', plot(
                f'Fig. {10 + i}: coarse position, {axis.upper()} [m] (limit d_max,s)', [
                    series(f'{STATE}.coarse_pos_{axis}_m', 'y_s', COLORS['coarse']),
                    *limit_lines(limit('coarse.stroke_m', axis), 'd_max,s')])),
            add(f'Plot!coarse_vel_{axis}', plot(
                f'Fig. {10 + i}: coarse velocity, {axis.upper()} [m/s] (limit v_max,s)', [
                    series(f'{STATE}.coarse_vel_{axis}_mps', 'v_s', COLORS['coarse']),
                    *limit_lines(limit('coarse.v_max_mps', axis), 'v_max,s')])),
            add(f'Plot!coarse_torque_{axis}', plot(
                f'Fig. {10 + i}: coarse torque, {axis.upper()} [N m] (limit u_max,s)', [
                    series(f'{COARSE_CMD}.torque_{axis}_nm', 'MPC torque u_s', COLORS['ref']),
                    series(f'{STATE}.applied_torque_{axis}_nm', 'applied', COLORS['coarse']),
                    *limit_lines(limit('coarse.u_max_nm', axis), 'u_max,s')]))))
    tabs.append({'title': 'Figs. 10-11 coarse limits', 'layout': split(
        'row', coarse_cols[0], coarse_cols[1])})

    # events: governor decisions, MPC status, safe stops, one arrival per target
    states = add('StateTransitions!status', {
        'paths': [
            {'value': f'{EVENTS}.kind', 'timestampMethod': 'receiveTime',
             'label': 'governor event'},
            {'value': f'{COARSE_REF}.status', 'timestampMethod': 'receiveTime',
             'label': 'governor step'},
            {'value': f'{COARSE_CMD}.status_x', 'timestampMethod': 'receiveTime',
             'label': 'MPC x'},
            {'value': f'{COARSE_CMD}.status_y', 'timestampMethod': 'receiveTime',
             'label': 'MPC y'},
            {'value': f'{STATE}.fault', 'timestampMethod': 'receiveTime',
             'label': 'sim fault'},
            {'value': f'{ARRIVALS}.reached', 'timestampMethod': 'receiveTime',
             'label': 'target reached'},
        ],
        'isSynced': True})
    scale = add('Plot!speed_scale', plot('Governor speed scale (1 = nominal, < 1 slowed)', [
        series(f'{COARSE_REF}.speed_scale', 'speed scale', COLORS['ref'])]))
    table = add('Table!events', {'topicPath': EVENTS})
    raw = add('RawMessages!events', {'topicPath': EVENTS, 'diffEnabled': False,
                                     'diffMethod': 'custom', 'diffTopicPath': '',
                                     'showFullMessageForDiff': False})
    arrivals = add('Table!arrivals', {'topicPath': ARRIVALS})
    tabs.append({'title': 'Events', 'layout': split(
        'row', column(states, scale), column(table, arrivals, raw), 55.0)})

    panels['Tab!figures'] = {'activeTabIdx': 0, 'tabs': tabs}
    return {
        'configById': panels,
        'globalVariables': {},
        'userNodes': {},
        'playbackConfig': {'speed': 1},
        'layout': 'Tab!figures',
    }


def layout_text(params: Path) -> str:
    """Return the layout JSON text for a params file."""
    return json.dumps(build_layout(load_params_yaml(params)), indent=2) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Write (or --check) the layout file."""
    parser = argparse.ArgumentParser(prog='make_foxglove_layout', description=__doc__.strip()
                                     .splitlines()[0])
    parser.add_argument('--params', default=str(ROOT / 'config' / 'default.yaml'))
    parser.add_argument('--out', default=str(ROOT / 'config' / 'foxglove_layout.json'))
    parser.add_argument('--check', action='store_true',
                        help='exit 1 if --out differs from what --params give')
    args = parser.parse_args(argv)
    text = layout_text(Path(args.params))
    out = Path(args.out)
    if args.check:
        same = out.is_file() and out.read_text(encoding='utf-8') == text
        state = 'up to date' if same else 'out of date: run tools/make_foxglove_layout.py'
        print(f'{out}: {state}')
        return 0 if same else 1
    out.write_text(text, encoding='utf-8')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
