# The estimator's view of the transducer.
std_msgs/Header header
uint64 last_index
float64 displacement        # m (tube: elongation; stack: compression)
float64 strain              # 1 (displacement / initial length)
float64 strain_rate         # 1/s (NaN if not estimated)
float64 load_force          # N (NaN if not estimated)
float64 charge              # C (NaN if not estimated)
float64 energy              # J, field energy U_c,diel (NaN if not estimated)
float64 capacitance         # F
float64[] covariance        # row-major state covariance, empty if none
