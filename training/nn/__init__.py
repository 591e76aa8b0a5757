"""Neural-network building blocks shared by the policies (1-D conditional U-Net, image encoders,
normalisation). Heavy imports (torch) happen in the submodules, not here."""
