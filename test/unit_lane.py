"""Which pure tests `make unit` (the inner loop, under a minute) leaves to `make test`.

`make unit` runs ``-m "not integration and not slow"``; `make test` runs everything. A pure test is ``slow``
when it is marked so in its file, or named in LONG_PURE_TESTS: the pure tests whose longest case took 8 s or
more in a run of the pure layers on this 2-core machine at load 11 (MEASURED; about 1 s of CPU: a few
measured cases read 8-12 x their CPU time there). They are statistical properties (Monte Carlo coverage,
the 2000 simulated dwells), minutes of a simulated pressure loop or rig, and bag replays and figures through
the CLI. The CLI's one-line errors for bad input stay in the inner loop (many cheap cases). Nothing is
dropped: each of them runs in every `make test`.

Names are ``file::function`` (every case of a parametrized test); test_unit_lane.py fails on a name that
no longer exists, so the list cannot silently go stale.
"""

from __future__ import annotations

import pytest

MEASURED = "2026-12-25 06:26-06:42, `pytest -m 'not integration' -n 2 --durations=0`, load 10-12"

LONG_PURE_TESTS = frozenset(
    {
        "test/test_bag.py::test_bad_inputs_give_clear_errors",
        "test/test_bag.py::test_garbage_metadata_is_one_error_line",
        "test/test_bag.py::test_mcap_bulk_path_equals_generic_reader",
        "test/test_bag.py::test_reindex_rebuilds_metadata_of_an_unfinished_bag",
        "test/test_bag.py::test_reindex_recovers_a_half_written_mcap_like_mcap_recover",
        "test/test_bag.py::test_replay_recovers_the_true_transmissibility",
        "test/test_bag.py::test_replay_same_numbers_from_both_storages_and_without_cam",
        "test/test_bag.py::test_sample_bag_replays_from_the_cli",
        "test/test_commissioning_calibration.py::test_the_procedures_find_the_sims_hidden_gain_offset_and_transducer_zero",
        "test/test_commissioning_preflight.py::test_a_healthy_rig_passes_and_leaves_the_valve_closed_and_the_cam_stopped",
        "test/test_commissioning_preflight.py::test_each_injected_fault_fails_the_check_naming_its_part",
        "test/test_compare.py::test_compare_command_reports_sentences_json_and_a_figure",
        "test/test_compare.py::test_same_rig_different_seeds_is_not_significant_and_a_1_percent_stiffer_spring_is",
        "test/test_control_pressure_loop.py::test_healthy_rig_reaches_setpoint_without_a_fault",
        "test/test_control_pressure_loop.py::test_ripple_noise_and_thermal_droop_raise_no_fault_over_minutes",
        "test/test_control_pressure_steps.py::test_a_counting_error_does_not_outlive_the_slowest_heat_exchange",
        "test/test_devices_driver.py::test_a_board_under_a_long_command_stream_keeps_bounded_memory",
        "test/test_estimation.py::test_a_dwell_opened_before_the_cam_arrived_fits_its_long_window_at_the_cam_speed",
        "test/test_estimation.py::test_a_slower_motor_gives_one_dwell_per_step_not_a_dwell_per_approach",
        "test/test_estimation.py::test_intervals_stay_honest_when_the_lvdt_is_read_faster_than_its_bandwidth",
        "test/test_estimation.py::test_live_chunking_and_offline_batch_give_identical_points",
        "test/test_estimation.py::test_pipeline_waits_out_transients_and_meets_each_step",
        "test/test_estimation.py::test_steady_state_test_rejects_a_transient_and_accepts_steady_state",
        "test/test_estimation_policy.py::test_step_free_response_matches_a_simulated_step",
        "test/test_foreign_bags.py::test_a_bag_without_any_point_says_so_and_fails_with_require_points",
        "test/test_foreign_bags.py::test_every_dwell_of_a_bag_whose_cam_ramps_gives_its_point",
        "test/test_identification.py::test_a_curve_without_its_peak_is_fitted_on_its_flank_with_honest_intervals",
        "test/test_identification.py::test_jacobian_intervals_cover_95_percent_by_monte_carlo",
        "test/test_identification.py::test_joint_fit_intervals_cover_95_percent",
        "test/test_identification.py::test_noisy_curves_meet_the_accuracy_goals",
        "test/test_identification_cli.py::test_a_curve_below_its_resonance_is_fitted_on_its_flank_and_says_so",
        "test/test_identification_cli.py::test_fit_json_and_out_folder",
        "test/test_identification_cli.py::test_fit_on_an_analysers_uff_without_stds_takes_the_uncertainty_from_the_scatter",
        "test/test_identification_cli.py::test_fit_on_the_uff_file_gives_the_parameters_of_curve_csv",
        "test/test_identification_plan.py::test_rigs_from_wide_ranges_are_tuned_or_told_why_not",
        "test/test_net.py::test_cli_ca_issue_and_refusals",
        "test/test_sim.py::test_sim_rig_seeded_fuzz_campaign",
        "test/test_sim.py::test_sim_rig_survives_every_legal_command_fault_and_restart::runTest",
        "test/test_theory_cli.py::test_curve_from_geometry_and_pressure",
        "test/test_theory_cli.py::test_curve_from_k_zeta_writes_csv_and_png",
        "test/test_theory_cli.py::test_design_json",
        "test/test_theory_cli.py::test_discrepancies_json",
        "test/test_theory_cli.py::test_figures",
        "test/test_theory_cli.py::test_hinf_json",
        "test/test_tune.py::test_chosen_pressure_is_within_half_a_percent_of_the_best_true_peak",
    }
)


def function_id(item: pytest.Item) -> str:
    """``test/<file>.py::<function>`` of a test item (without its parameters)."""
    return item.nodeid.split("[", 1)[0]


def mark_long_tests(items: list[pytest.Item]) -> None:
    """Mark the tests of LONG_PURE_TESTS ``slow`` (called at collection, before ``-m`` selects)."""
    for item in items:
        if function_id(item) in LONG_PURE_TESTS:
            item.add_marker(pytest.mark.slow)
