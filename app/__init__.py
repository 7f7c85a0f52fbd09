"""The browser application (viser), installed as ``estrip_app`` from the app/ folder: ``estrip-app`` serves it.

Which module does what, and which thread may touch what, is in the README's "How it is built".
"""
