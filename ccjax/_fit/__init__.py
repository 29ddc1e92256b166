"""Layer 6: fitting control cages to scans with optimistix (`solve.fit_cage`), and the host-side pieces it
uses: starting cages, correspondences, regularisers, metrics.
"""
