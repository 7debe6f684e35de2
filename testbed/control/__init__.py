"""Control core: graphs, fixed-time protocols, predictor, plant, bounds and formations (paper Sections II-IV)."""
