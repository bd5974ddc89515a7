"""floquet"""
