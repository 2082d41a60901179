"""Usage analytics: the SQL views, option matching, typical cycles, weighbridge tickets."""
