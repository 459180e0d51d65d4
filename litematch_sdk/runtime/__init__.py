"""Running the network: `StereoMatcher` (matcher), its result, options and backend opening, input
planning, the memory estimate, output screening, validity filters and pictures."""
