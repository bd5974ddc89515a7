"""model_a_stability"""
