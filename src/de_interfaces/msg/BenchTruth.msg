# The external sensors and the model's true values, at the end of a block.
std_msgs/Header header
uint64 last_index
float64 displacement        # m, laser sensor (with its noise)
float64 strain              # 1
float64 force               # N, load cell (with its noise)
float64 capacitance         # F, true
float64 charge              # C, true
float64 energy              # J, true
float64 voltage_p           # V, true voltage across C_p
