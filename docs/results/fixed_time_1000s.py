"""The fixed-time signal's 1000 s seed-0 rows, as docs/results/history.md records them.

They do not depend on the planner, so the result printers of later sessions compare DSIP with
these instead of rerunning the signal. Keyed by (layout, density): mean time loss s, mean depart
delay s, mean total delay s, mean speed m/s, throughput veh/h.
"""

DENSITIES = ("MinD", "LowD", "MedD", "HigD", "MaxD")
# The metrics.json keys of FIXED_TIME's figures, in their order.
KEYS = ("mean_time_loss_s", "mean_depart_delay_s", "mean_total_delay_s", "mean_speed_mps",
        "throughput_veh_per_h")
FIXED_TIME = {
    (4, "MinD"): (129.47, 163.91, 277.35, 2.22, 3340.80),
    (4, "LowD"): (134.26, 211.79, 320.29, 2.15, 3358.80),
    (4, "MedD"): (135.52, 253.25, 354.31, 2.14, 3409.20),
    (4, "HigD"): (138.16, 285.34, 383.21, 2.10, 3387.60),
    (4, "MaxD"): (138.08, 311.09, 404.90, 2.11, 3430.80),
    (6, "MinD"): (73.36, 116.74, 211.47, 3.59, 6458.40),
    (6, "LowD"): (67.50, 128.57, 238.65, 3.83, 7192.80),
    (6, "MedD"): (61.99, 135.65, 269.63, 4.08, 8074.80),
    (6, "HigD"): (55.53, 130.50, 287.32, 4.40, 9324.00),
    (6, "MaxD"): (57.82, 141.91, 311.53, 4.26, 10155.60),
    (8, "MinD"): (69.16, 82.87, 168.98, 3.75, 9849.60),
    (8, "LowD"): (65.67, 111.76, 208.42, 3.90, 10767.60),
    (8, "MedD"): (61.08, 124.10, 237.69, 4.10, 12088.80),
    (8, "HigD"): (63.92, 164.49, 276.01, 3.96, 12736.80),
    (8, "MaxD"): (63.97, 215.37, 311.80, 3.96, 12801.60),
}
