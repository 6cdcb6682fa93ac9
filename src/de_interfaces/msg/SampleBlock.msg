# A block of uniformly sampled values of one signal.
std_msgs/Header header      # stamp: time of data[0]
uint64 first_index          # stream index of data[0], counted from 0
float64 sample_rate         # Hz
float64[] data
