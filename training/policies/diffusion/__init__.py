"""The Diffusion Policy shared by π_lo, the flat DP baseline and MimicPlay's low level: one
architecture whose global conditioning is built from the batch keys its config names."""
