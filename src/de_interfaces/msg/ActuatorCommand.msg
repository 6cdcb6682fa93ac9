# The power stage input, computed from the measured samples up to last_index.
std_msgs/Header header
uint64 last_index           # the last measured sample this command was computed from
uint8 VOLTAGE=0             # voltage-controlled stage: HVA, or flyback with hysteresis voltage control
uint8 POWER=1               # flyback converter driven directly: charge / off / discharge
uint8 mode
float64 voltage             # V, mode VOLTAGE (the bench adds the probing signal where configured)
int8 power                  # +1 charge, 0 off, -1 discharge, mode POWER
float64 peak_current        # A, flyback magnetizing peak current I_m,max, mode POWER
