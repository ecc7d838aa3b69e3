"""The decomposed Gaussian avatar (face, hands, body, cloth), its posing, rendering and files."""
