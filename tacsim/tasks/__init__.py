"""Robot tasks simulated with tacsim sensors: `insertion` (the T3 paper's pin-insertion experiment)."""
