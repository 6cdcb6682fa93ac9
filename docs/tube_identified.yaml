# Tube bench parameters identified from Table II of 000_5ecb031110125d4a.txt by
# `de_identify --json docs/tube_identification.json --out docs/tube_identified.yaml --force`: cost 3.7087 -> 1.1305.
/**/bench:
  ros__parameters:
    tube_axial_viscosity: 491900.2664908241
    tube_creep_modulus: 20613.216377979883
    tube_hoop_viscosity: 860581.105594288
