# What a controller is to track, from the time in header.stamp on.
std_msgs/Header header
uint8 DISPLACEMENT=0
uint8 STRAIN=1
uint8 VOLTAGE=2
uint8 FORCE=3
uint8 ENERGY=4
uint8 quantity
float64 value               # m, 1, V, N or J
