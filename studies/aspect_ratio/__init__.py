"""aspect_ratio"""
