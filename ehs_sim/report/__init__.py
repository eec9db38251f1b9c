"""Rendering of reports and figures: the reproduction's report (tables beside the paper's, checks,
discussion) and the paper's figures."""
