"""The benchmark's report (not its timings: speed belongs to `ehra bench`, not to tests)."""
from ehra_ros.bench import suite


def synthetic_result():
    graph = {'us_per_period': 900.0, 'real_time_factor': 1.11, 'stepping_wall_s': 18.0, 'ratio_to_ring': 2.0,
             'peak_rss_MiB': {'plant': 70.0, 'recorder': 85.0}, 'cpu_us_per_period': 1500.0,
             'cpu_us_per_period_by_node': {'plant': 400.0, 'recorder': 700.0}}
    return {'machine': {'cpus': 2, 'processor': 'x86_64', 'python': '3.11.7', 'platform': 'Linux', 'date': 'today'},
            'ring_us_per_cycle': {'events': 450.0, 'default': 1000.0, 'events_all': [450.0]},
            'ring_cpu_us_per_cycle': 600.0, 'graph_duration_s': 20.0, 'graph_control_period_s': 1e-3,
            'graph_with_recorder': dict(graph, recorded_min_step_count=20000, steps=20000),
            'graph_without_recorder': dict(graph, us_per_period=800.0, ratio_to_ring=1.78),
            'graph_realtime_flow_ftc': {'steps': 20000, 'real_time_factor': 1.0, 'recorded_min_step_count': 20000,
                                        'command_latency_us': {'count': 20000, 'median': 812.0, 'p99': 2400.4,
                                                               'max': 9100.0},
                                        'watchdog_trips': 0},
            'in_process_case_1ms_s': 0.9, 'in_process_case_0p1ms_s': 6.0, 'sim_table_s': 6.5,
            'targets': suite.TARGETS}


def test_markdown_reports_every_figure_with_its_ratio_and_target():
    text = suite.markdown(synthetic_result())
    assert '| graph lockstep 1 kHz, with recorder | 900 us/period, RTF 1.11 | 2.00 | RTF >= 1.2, ratio <= 1.5 |' in text
    assert '| graph lockstep 1 kHz, no recorder | 800 us/period, RTF 1.11 | 1.78 | ratio <= 1.3 |' in text
    assert '20000 of 20000 steps' in text and 'recorder 85 MiB' in text
    assert '2 cores' in text
    # CPU per period, its floor on the cores, and what the RTF target allows (1 ms / 1.5 on 2 cores)
    assert '| CPU time per cycle, all 4 ring processes | 600 us |' in text
    assert ('1500 us (floor on 2 cores: 750 us); plant 400, recorder 700 | 2.50 (CPU) | <= 1300 us (the RTF '
            'allows 1667 us) |') in text
    assert ('| graph realtime 1 kHz, with recorder, case 3 flow_ftc | command latency median 812 us, p99 2400 us, '
            'max 9100 us; watchdog trips 0; step topics 20000 of 20000 in the bag |  | no trip, no loss |') in text


def test_update_readme_replaces_only_the_marked_section(tmp_path):
    readme = tmp_path / 'README.md'
    readme.write_text(f'intro\n{suite.README_START}\nold figures\n{suite.README_END}\nafter\n')
    suite.update_readme(synthetic_result(), readme)
    text = readme.read_text()
    assert text.startswith('intro\n') and text.endswith('\nafter\n')
    assert 'old figures' not in text and '900 us/period' in text


def test_node_report_lines_are_read_back_as_written():
    """The log lines ehra bench reads (ehra_ros.ros.node_reports): what the nodes write, parsed."""
    from ehra_ros.ros import node_reports

    log = '\n'.join(['[INFO] [1.0] [plant]: ' + node_reports.run_complete_line(20000, 20.0, 16.25),
                     '[WARN] [2.0] [plant]: ' + node_reports.watchdog_trips_line(3),
                     node_reports.resource_line('plant', 81.84, 30.5, 24.125),
                     node_reports.resource_line('recorder', 96.2, 7.752, None)])
    assert node_reports.parse_run_complete(log) == node_reports.RunPace(20000, 16.25, 812.5)
    assert node_reports.parse_watchdog_trips(log) == 3 and node_reports.parse_watchdog_trips('') == 0
    assert node_reports.parse_resource_lines(log) == {
        'plant': node_reports.ResourceUsage(81.8, 30.5, 24.125), 'recorder': node_reports.ResourceUsage(96.2, 7.752, None)}
    # A node log from an earlier version (the format these parsers keep reading).
    assert node_reports.parse_resource_lines('[fdi] peak RSS 81.1 MiB, CPU 4.626 s (3.922 s after start-up)') == {
        'fdi': node_reports.ResourceUsage(81.1, 4.626, 3.922)}


def test_plugin_cost_is_measured_on_the_three_kinds_of_lane_and_reported():
    """`ehra bench --plugins` on a tiny sweep: every figure measured (not its size: that is the bench's)."""
    from ehra_ros.bench import plugin_cost

    result = plugin_cost.measure(scenarios=2, duration_s=0.02, repeat=1)
    lanes = result['lane_cpu_s']
    assert set(lanes) == {plugin_cost.OURS, plugin_cost.ARRAY_PLUGIN, plugin_cost.SCALAR_PLUGIN}
    assert all(seconds > 0.0 for seconds in lanes.values()) and result['one_sim_run_cpu_s'] > 0.0
    assert result['array_plugin_over_ours'] == lanes[plugin_cost.ARRAY_PLUGIN] / lanes[plugin_cost.OURS]
    text = plugin_cost.markdown(result)
    assert f'{result["array_plugin_over_ours"]:.2f} x ours' in text
    assert f'{result["scalar_plugin_lane_over_one_sim_run"]:.2f} x one `ehra sim` run' in text
