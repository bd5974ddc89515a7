"""model_b"""
