# koopman_nav ROS 2 parameters: one file, one top-level key per node, each with ros__parameters
# (the nav2 layout). Nested groups become dotted parameter names (prediction.rank, ...).
# Units are given in the comments; the defaults are those of the code, and a test keeps the two
# equal. How the defaults were chosen, with the measured figures: README, "Prediction benchmark".
koopman_mpc:
  ros__parameters:
    # Koopman obstacle predictor, one per tracked obstacle (koopman_nav.prediction.KoopmanConfig).
    # The preset fills these; every value given here overrides it, so to fly the paper's literal
    # pipeline set preset: paper and remove the keys marked [preset].
    prediction:
      preset: default               # 'default' (measured best) or 'paper'
      ts: 0.2                       # [s] sampling period of the obstacle tracks (Ts)
      koopman_period_s: 1.0         # [s] T_kappa, spacing of the history vectors
      history_vectors: 25           # [-] O, history vectors in the buffer (paper: 5..25) [preset]
      delay_lags: [0, 5, 10, 15, 20, 25, 30]  # [samples] delay embedding lags [preset]
      lifting: p                    # 'p', 'pv' or 'pva' lifting function [preset]
      constant_observable: true     # append the observable 1 [preset]
      snapshots: all                # 'all' (pairs at Ts), 'kappa' (paper) or 'strided' [preset]
      stride_samples: 0             # [samples] pair spacing of 'strided'; 0 = T_kappa / Ts
      max_eigen_phase_rad: 2.356194490192345  # [rad] 0.75 pi, alias guard [preset]
      max_growth_per_s: 1.1         # [1/s] largest growth factor of the fitted dynamics [preset]
      rank: 5                       # [-] truncation rank of the pseudo-inverse; 0 = full [preset]
      rcond: 1.0e-06                # [-] relative singular-value cut-off
      rollout: lifted               # 'lifted' (paper) or 'shift' [preset]
      savgol_window: 11             # [samples] Savitzky-Golay window; 0 = off [preset]
      savgol_polyorder: 3           # [-] Savitzky-Golay polynomial order [preset]
      select_lag_spacings: [5, 10]  # [samples] lag spacings validated online [preset]
      select_savgol_windows: [11, 21, 41]  # [samples] smoothing windows validated [preset]
      select_ranks: [5]             # [-] truncation ranks validated; 0 = none [preset]
      select_constant_velocity: true  # validate constant velocity too, use it if better [preset]
      validation_steps: 15          # [samples] horizon of the online validation
      validation_origins: 3         # [-] validation origins
      selection_period_s: 5.0       # [s] how often the online selection is repeated
      selection_margin: 0.05        # [-] relative gain another candidate needs to be chosen
      max_speed_m_s: 15.0           # [m/s] top speed of an obstacle; faster rollouts fall back
      fallback_window: 6            # [samples] line fit of the constant-velocity fallback
      max_gap_s: 1.0                # [s] a longer gap in a track restarts its history
