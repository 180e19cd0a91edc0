"""Offline analysis of bags: metrics against a bag of known content, the cross-case table,
an independent MCAP reader on a project bag, and the figures."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import contract
from ehra_ros.offline.bag_analysis import read_bag, run_metrics, step_series
from ehra_ros.model.metrics import table_order
from ehra_ros.cli.main import main as ehra_main
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.leakage_truth import true_leakage_fault_rad_s3
from ehra_ros.model.metrics import RunMetrics, format_table
from ehra_ros.model.parameters import DEG, PlantParameters
from ehra_ros.model.plant import ActuatorFaults, EhraPlant
from ehra_ros.sim.runner import run

import synthetic_bags as known


@pytest.fixture(scope='module')
def known_bags(tmp_path_factory):
    directory = tmp_path_factory.mktemp('known')
    return {controller: known.write_known_run(directory / f'case2_{controller}', controller)
            for controller in ('abtsmc', 'pidc')}


def test_a_step_without_its_command_or_flag_takes_the_previous_value(tmp_path, known_bags):
    """A lost message leaves a gap that is held, noted, and not shifted onto later steps."""
    bag = known.write_known_run(tmp_path / 'gaps', 'pidc', drop=(
        (contract.VALVE_COMMAND, 20), (contract.FAULT_FLAG, 150), (contract.FAULT_FLAG, 151)))
    complete, gappy = read_bag(known_bags['pidc']), read_bag(bag)
    metrics = run_metrics(gappy)
    assert metrics.samples == known.STEPS                    # not cut at the first gap
    assert metrics.detection_time_s == pytest.approx(1.52)   # flag held False over 1.50-1.51 s
    assert run_metrics(complete).detection_time_s == pytest.approx(1.5)
    command = gappy.series[bag_analysis.COMMAND]
    assert math.isnan(command[20]) and not gappy.present[bag_analysis.COMMAND][20]
    assert np.array_equal(np.delete(command, 20), np.delete(complete.series[bag_analysis.COMMAND], 20))
    assert any('command_V: 1 step(s)' in note for note in gappy.notes)
    assert any('fault_flag: 2 step(s)' in note for note in gappy.notes)


def test_metrics_of_a_bag_with_known_content(known_bags):
    metrics = run_metrics(read_bag(known_bags['pidc']))
    assert metrics.case == 2 and metrics.controller == 'pidc'
    assert metrics.samples == known.STEPS
    assert metrics.duration_s == pytest.approx(known.STEPS * known.PERIOD_S)
    assert metrics.l2_error_deg == pytest.approx(known.L2_ERROR_DEG, abs=1e-12)    # RMS of the 3-sample pattern
    assert metrics.iae_deg_s == pytest.approx(known.IAE_DEG_S, abs=1e-9)
    assert metrics.max_abs_error_deg == pytest.approx(known.MAX_ABS_ERROR_DEG, abs=1e-12)
    assert metrics.paper_l2_error_deg == 0.46                                      # paper, case 2, PIDC
    assert metrics.detection_time_s == pytest.approx(known.DETECTION_SAMPLE * known.PERIOD_S)
    assert metrics.false_alarms_before_onset == 2                                  # samples 10-12 and 40
    assert metrics.fault_estimate_rmse_deg == pytest.approx(known.ESTIMATE_OFFSET_DEG, abs=1e-9)
    assert metrics.max_abs_command_V == pytest.approx(known.MAX_COMMAND_V, abs=1e-12)


def test_analyze_json_has_the_sim_field_names_and_the_table_order(known_bags, capsys):
    assert ehra_main(['analyze', str(known_bags['abtsmc']), str(known_bags['pidc']), '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    sim_fields = {f.name for f in dataclasses.fields(RunMetrics)}
    analysis_only = {'bag', 'controller_name', 'fdi_name', 'external', 'sensor_isolation', 'command_latency_us', 'mode'}
    assert [set(r) - analysis_only for r in rows] == [sim_fields, sim_fields]
    assert [(r['command_latency_us'], r['mode']) for r in rows] == [(None, None)] * 2  # synthetic bags: no plant summary
    assert [r['controller'] for r in rows] == ['pidc', 'abtsmc']   # case, then pid, pidc, tsmc, abtsmc
    assert rows[0]['bag'] == str(known_bags['pidc'])
    assert rows[0]['false_alarms_before_onset'] == 2


def test_analyze_text_prints_the_paper_table_and_the_fdi_metrics(known_bags, capsys):
    assert ehra_main(['analyze', str(known_bags['pidc'])]) == 0
    out = capsys.readouterr().out
    assert out.startswith(format_table([run_metrics(read_bag(known_bags['pidc']))]))
    assert 'false alarms' in out and 'f_s_hat RMSE [deg]' in out and f'bag: {known_bags["pidc"]}' in out


def test_table_order_is_case_then_pid_pidc_tsmc_abtsmc():
    def row(case, controller):
        return RunMetrics(case, controller, 0, None, 0, 0, None, 0, None, 0, 0, 0)
    rows = [row(2, 'abtsmc'), row(1, 'tsmc'), row(2, 'pid'), row(1, 'pid'), row(1, 'abtsmc'), row(1, 'pidc')]
    assert [(r.case, r.controller) for r in sorted(rows, key=table_order)] == [
        (1, 'pid'), (1, 'pidc'), (1, 'tsmc'), (1, 'abtsmc'), (2, 'pid'), (2, 'abtsmc')]


def test_true_leakage_fault_equals_the_plants_leakage_term_of_dx3_dt():
    """f_a (eq 9) = the change of d(A P_L / J)/dt that the fault leakage C_t causes in the plant."""
    params = PlantParameters()
    plant = EhraPlant(params, 1e-3)
    for angle, p1, p2, ct in ((0.1, 6.0e6, 3.0e6, 4.5e-10), (-0.2, 2.0e6, 7.5e6, 2.0e-10), (0.0, 5.0e6, 5.0e6 + 300,
                                                                                            4.5e-10)):
        state = (angle, 0.3, p1, p2)
        healthy = plant.derivative(state, 1.0, ActuatorFaults())
        faulty = plant.derivative(state, 1.0, ActuatorFaults(leakage_coefficient=ct))
        scale = params.displacement_m3_rad / params.inertia_kg_m2
        expected = scale * ((faulty[2] - faulty[3]) - (healthy[2] - healthy[3]))
        got = float(true_leakage_fault_rad_s3(params, angle, p1, p2, ct))
        assert got == pytest.approx(expected, rel=1e-9)


def test_figures_are_written_for_each_figure(known_bags, tmp_path, capsys):
    figures = tmp_path / 'figures'
    assert ehra_main(['analyze', str(known_bags['abtsmc']), str(known_bags['pidc']), '--figures', str(figures)]) == 0
    names = sorted(p.name for p in figures.iterdir())
    assert names == ['fig3_case2_abtsmc.png', 'fig3_case2_pidc.png', 'fig5_case2_controllers.png',
                     'fig7_case2_abtsmc.png']
    for path in figures.iterdir():
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and path.stat().st_size > 20_000, path
    assert 'figure: ' in capsys.readouterr().out


def test_figures_plot_the_bags_signals(known_bags, tmp_path, monkeypatch):
    """Not only a PNG: each curve of Fig. 3 and of the tracking figure holds the recorded signal,
    in the units on its axis (the known run's angle, fault, estimate and error pattern)."""
    from pathlib import Path

    from ehra_ros.offline import figures

    curves, original = {}, figures._finish

    def keep(fig, path):
        curves[Path(path).name] = {line.get_label(): (np.asarray(line.get_xdata()), np.asarray(line.get_ydata()))
                                   for ax in fig.axes for line in ax.get_lines()}
        return original(fig, path)

    monkeypatch.setattr(figures, '_finish', keep)
    recorded = read_bag(known_bags['abtsmc'])
    figures.figure_3(recorded, tmp_path / 'fig3.png')
    figures.figure_tracking([recorded], tmp_path / 'tracking.png')
    signals = [known.known_signals(k) for k in range(known.STEPS)]
    t = np.array([s['t'] for s in signals])
    fig3 = curves['fig3.png']
    for label, name in (('true angle $q$', 'angle'), ('true fault $f_s$', 'fault'),
                        (r'NUIO estimate $\hat f_s$', 'estimate')):
        x, y = fig3[label]
        np.testing.assert_allclose(x, t, atol=1e-12)
        np.testing.assert_allclose(y, np.array([s[name] for s in signals]) / DEG, atol=1e-9, err_msg=label)
    errors = [y for label, (x, y) in curves['tracking.png'].items()
              if len(y) == known.STEPS and np.allclose(y[:3], known.ERROR_PATTERN_DEG, atol=1e-9)]
    assert errors, 'the tracking figure has no curve with the known error pattern [deg]'
    np.testing.assert_allclose(errors[0], np.resize(known.ERROR_PATTERN_DEG, known.STEPS), atol=1e-9)


def test_every_controller_type_has_its_own_figure_colour():
    from ehra_ros.model.controllers import CONTROLLER_TYPES
    from ehra_ros.offline.figures import CONTROLLER_COLOURS

    colours = [CONTROLLER_COLOURS.get(c) for c in CONTROLLER_TYPES]
    assert None not in colours and len(set(colours)) == len(colours), CONTROLLER_COLOURS


# --- a bag recorded by the node graph -------------------------------------------------------

@pytest.mark.graph
def test_project_bag_decodes_with_mcap_and_mcap_ros2_support(case1_abtsmc_graph_bag):
    """An independent reader (mcap + mcap-ros2-support, Foxglove's) sees the same messages as
    rosbags, in the contract's types, and every step message is logged at its sample time."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    recorded = read_bag(case1_abtsmc_graph_bag)
    period_ns = round(recorded.control_period_s * 1e9)
    (mcap_file,) = case1_abtsmc_graph_bag.glob('*.mcap')
    angles, flags, run_info, counts, off_stamp = [], [], [], {}, {}
    estimate_log_times, flag_log_times = [], []
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic in contract.BY_NAME and topic != contract.RUN_INFO:
                assert schema.name == contract.topic(topic).msgtype, topic
            if hasattr(decoded, 'header'):
                stamp = decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec
                if message.log_time != stamp:
                    off_stamp[topic] = off_stamp.get(topic, 0) + 1
                if topic != contract.DIAGNOSTICS:
                    assert decoded.header.frame_id == contract.FRAME_ID and stamp % period_ns == 0, topic
            if topic == contract.RAW_JOINT_STATE:
                assert list(decoded.name) == [contract.VANE_JOINT]
                angles.append(decoded.position[0])
            elif topic == contract.ESTIMATED_ANGLE:
                estimate_log_times.append(message.log_time)
            elif topic == contract.FAULT_FLAG:
                flags.append(decoded.data)
                flag_log_times.append(message.log_time)
            elif topic == contract.RUN_INFO:
                run_info.append(json.loads(decoded.data)['node'])
    assert off_stamp == {}, f'messages not logged at their header stamp: {off_stamp}'
    assert flag_log_times == estimate_log_times  # the headerless flag is logged at its estimate's stamp
    # The four announcements of the graph, and the recorder's readiness (which the analysis leaves out).
    assert sorted(run_info) == sorted([*contract.GRAPH_NODES, contract.RECORDER]) and len(recorded.run_info) == 4
    assert counts.pop(contract.RUN_INFO) == 5
    del recorded.counts[contract.RUN_INFO]
    assert counts == recorded.counts
    assert np.array_equal(np.array(angles), recorded.series[bag_analysis.TRUTH][:, 1])
    assert np.array_equal(np.array(flags, dtype=float), recorded.series[bag_analysis.FAULT_FLAG])
    assert sorted(run_info) == ['controller', 'fault_injector', 'fdi', 'plant', 'recorder']


@pytest.mark.graph
def test_bag_table_equals_the_sim_table_for_the_same_run(case1_abtsmc_graph_bag, capsys):
    """Lockstep graph run vs in-process runner, same 5 s: `ehra analyze` prints the table of `ehra sim`."""
    recorded = read_bag(case1_abtsmc_graph_bag)
    steps = round(recorded.run_info['plant']['rig']['duration_s'] / recorded.control_period_s)
    assert {t: recorded.counts[t] for t in contract.STEP_TOPICS} == {t: steps for t in contract.STEP_TOPICS}, \
        'the recorder lost messages: the bag is incomplete'
    config = load_rig_config('case1', 'abtsmc')
    config = dataclasses.replace(config, scenario=dataclasses.replace(
        config.scenario, duration_s=recorded.run_info['plant']['rig']['duration_s']))
    sim_table = format_table([run(config).metrics])
    assert ehra_main(['analyze', str(case1_abtsmc_graph_bag)]) == 0
    bag_table = capsys.readouterr().out.split('\n\n')[0]
    assert bag_table == sim_table


@pytest.mark.graph
def test_figures_from_a_graph_bag(case1_abtsmc_graph_bag, tmp_path, monkeypatch):
    """Each figure of the graph's bag plots the bag's signals (the curves' data, taken from the
    figure objects as they are saved), in the units on its axes."""
    from pathlib import Path

    from ehra_ros.offline import figures

    curves, original = {}, figures._finish

    def keep(fig, path):
        curves[Path(path).name] = {line.get_label(): (np.asarray(line.get_xdata(), dtype=float),
                                                      np.asarray(line.get_ydata(), dtype=float))
                                   for ax in fig.axes for line in ax.get_lines()}
        return original(fig, path)

    monkeypatch.setattr(figures, '_finish', keep)
    written = figures.write_figures([read_bag(case1_abtsmc_graph_bag)], tmp_path)
    assert sorted(p.name for p in written) == ['fig3_case1_abtsmc.png', 'fig7_case1_abtsmc.png']
    assert all(p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' for p in written)
    series = step_series(read_bag(case1_abtsmc_graph_bag))
    expected = {'fig3_case1_abtsmc.png': {'true angle $q$': series.true_angle_rad / DEG,
                                          'true fault $f_s$': series.true_sensor_fault_rad / DEG,
                                          r'NUIO estimate $\hat f_s$': series.fault_estimate_rad / DEG,
                                          'fault flag': series.fault_flag.astype(float)},
                'fig7_case1_abtsmc.png': {'true disturbance $d$': series.true_disturbance_rad_s2,
                                          r'RBFNN estimate $\hat d$': series.disturbance_estimate_rad_s2,
                                          r'projection estimate $\hat f_a$': series.leakage_estimate_rad_s3}}
    for name, wanted in expected.items():
        for label, values in wanted.items():
            x, y = curves[name][label]
            np.testing.assert_allclose(x, series.time_s, atol=1e-12, err_msg=f'{name}: {label}')
            np.testing.assert_allclose(y, values, atol=1e-12, equal_nan=True, err_msg=f'{name}: {label}')
    assert math.isclose(series.time_s[-1], 5.0 - 1e-3) and series.fault_flag[-1]
    assert abs(series.fault_estimate_rad[-1] - series.true_sensor_fault_rad[-1]) < 0.5 * DEG


def test_runs_are_labelled_by_the_names_their_nodes_announced(known_bags, tmp_path):
    ours = read_bag(known_bags['pidc'])                  # announcements without a name: bags before the protocol
    assert (ours.controller_type, ours.controller_name, ours.fdi_name) == ('pidc', 'pidc', 'nuio')
    assert not ours.is_external('controller') and not ours.is_external('fdi')
    theirs = read_bag(known.write_known_run(tmp_path / 'ext', external={'controller': 'my_ctl', 'fdi': 'my_fdi'}))
    assert theirs.controller_type == 'my_ctl+my_fdi' and theirs.is_external('controller') and theirs.is_external('fdi')
    metrics = run_metrics(theirs)
    assert metrics.controller == 'my_ctl+my_fdi' and metrics.paper_l2_error_deg is None
    assert metrics.l2_error_deg == pytest.approx(known.L2_ERROR_DEG, abs=1e-12)


def test_analyze_compare_puts_built_in_and_external_runs_side_by_side(known_bags, tmp_path, capsys):
    external = known.write_known_run(tmp_path / 'case2_ext', external={'controller': 'my_ctl'})
    figures = tmp_path / 'figures'
    assert ehra_main(['analyze', str(known_bags['pidc']), str(external), '--compare', '--figures', str(figures)]) == 0
    out = capsys.readouterr().out
    table = out.split('figure:')[0]
    rows = {line.split()[1]: line for line in table.splitlines() if line.strip().startswith('2 ')}
    assert set(rows) == {'pidc', 'my_ctl'}
    assert 'pidc (ours)' in rows['pidc'] and ' 0.46 ' in rows['pidc']        # the paper's case-2 PIDC figure
    assert 'my_ctl (external)' in rows['my_ctl'] and 'nuio (ours)' in rows['my_ctl']
    assert 'paper, case 2 (L2 [deg]): PID 8.6, PIDC 0.46, TSMC 0.32, ABTSMC 0.24' in table
    assert (figures / 'fig5_case2_controllers.png').exists()   # the overlay of both


@pytest.mark.graph
def test_our_nodes_announce_by_the_join_protocol(case1_abtsmc_graph_bag):
    recorded = read_bag(case1_abtsmc_graph_bag)
    assert sorted(recorded.run_info) == sorted(contract.GRAPH_NODES)
    for role, info in recorded.run_info.items():
        assert contract.validate_announcement(info, recorded.control_period_s) == [], role
    assert (recorded.controller_name, recorded.fdi_name, recorded.controller_type) == ('abtsmc', 'nuio', 'abtsmc')


def test_samples_the_recorder_could_not_attribute_are_left_out(tmp_path):
    """The recorder's marks: the samples taken before it could tell a second publisher apart
    (copied to .../unattributed; some steps had the rogue's 10 V only, an overloaded controller
    missed them) and the foreign ones after (copied to .../foreign) are all left out: the
    rogue's command is never taken, and every step after the window keeps the controller's."""
    window, copied = range(100, 140), range(140, 200)
    run = read_bag(known.write_known_run(tmp_path / 'rogue', rogue_as_recorded=(window, copied)))
    command = run.series['command_V']
    expected = np.array([known.known_signals(k)['command'] for k in range(known.STEPS)])
    assert not np.any(command == 10.0)
    assert np.isnan(command[100:140]).all() and not run.present['command_V'][100:140].any()
    kept = np.ones(known.STEPS, dtype=bool)
    kept[100:140] = False
    np.testing.assert_array_equal(command[kept], expected[kept])
    unattributed = [n for n in run.notes if 'could not attribute them' in n]
    foreign = [n for n in run.notes if n.startswith('foreign samples left out')]
    assert len(unattributed) == 1 and unattributed[0].endswith(f'{contract.VALVE_COMMAND}: 60'), run.notes  # 40 + 20
    assert len(foreign) == 1 and foreign[0].endswith(f'{contract.VALVE_COMMAND}: 60'), run.notes
    assert not any(n.startswith('steps left out (NaN)') for n in run.notes), run.notes
    assert not any('malformed' in n for n in run.notes), run.notes


def test_steps_with_a_foreign_publishers_second_command_are_left_out_not_taken(tmp_path):
    """A bag marked with a foreign /ehra/valve_command publisher that holds two commands for some
    steps (the rogue's first): those steps are NaN and said, never the rogue's value, and the
    controller's commands are not called malformed; the steps with one command keep it."""
    rogue_steps = range(100, 160)
    run = read_bag(known.write_known_run(tmp_path / 'rogue', rogue_command_steps=rogue_steps))
    command = run.series['command_V']
    expected = np.array([known.known_signals(k)['command'] for k in range(known.STEPS)])
    assert np.isnan(command[100:160]).all()
    kept = np.ones(known.STEPS, dtype=bool)
    kept[100:160] = False
    np.testing.assert_array_equal(command[kept], expected[kept])
    assert not run.present['command_V'][100:160].any() and run.present['command_V'][kept].all()
    assert any(n.startswith('steps left out (NaN)') and f'{contract.VALVE_COMMAND}: 60' in n for n in run.notes), \
        run.notes
    assert not any('malformed' in n for n in run.notes), run.notes
    assert run.foreign_publishers == {contract.VALVE_COMMAND: ['/controller', '/rogue']}
