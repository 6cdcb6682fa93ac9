# The self-sensed capacitance of the transducer.
std_msgs/Header header      # stamp: time of the last sample used
uint64 last_index           # stream index of the last sample used
float64 capacitance         # F
float64 resistance          # series resistance, ohm (NaN if not estimated)
