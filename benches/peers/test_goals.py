"""The verdicts of goals.py on made-up figures (no ONNX Runtime needed): each goal's threshold on
both sides of it, and the arena line as `xalign inspect` prints it.

    python3 -m unittest discover -s benches/peers -p 'test_*.py'
"""
import os
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import goals  # noqa: E402


def conv_measure(ours_ms, s8s8_ms, u8s8_ms, gmacs=100.0, peak=100.0, ids=None):
    """compare.measure's shape for one shape per entry (named `ids`, else shape0, shape1, … which
    are none of the model's, so every shape is judged); ORT f32 at 1 ms so GMAC = gmacs."""
    order = ids or [f"shape{i}" for i in range(len(ours_ms))]
    ort = {}
    for sid, s, u in zip(order, s8s8_ms, u8s8_ms):
        ort[(sid, "s8s8", 1)] = {"median_ms": s}
        ort[(sid, "u8s8", 1)] = {"median_ms": u}
        ort[(sid, "f32", 1)] = {"median_ms": 1.0, "gmacs": gmacs}
    return {"ours": {(sid, "simd"): t for sid, t in zip(order, ours_ms)}, "ort": ort, "order": order,
            "peak": peak, "inst": "test", "per_cycle": 1, "ghz": peak}


def f32_measure(ours, ort_ms, extra=None):
    order = list(ours)
    m = {"ours": {(sid, "simd"): t for sid, t in ours.items()},
         "ort": {(sid, 1): {"median_ms": ort_ms[sid], "gmacs": 0} for sid in order}, "order": order}
    m["ours"].update(extra or {})
    return m


class Verdicts(unittest.TestCase):
    def status(self, rows, i=0):
        return rows[i][1]

    def test_conv_ratio_threshold_is_inclusive(self):
        rows = goals.goal_conv(conv_measure([2.0, 1.0], [2.0, 1.0], [1.99, 5.0]))
        self.assertEqual(self.status(rows, 0), "**met**")  # exactly 1.0× on both shapes
        self.assertIn("the model's 2 of 2 shapes, 1.00×", rows[0][2])
        self.assertEqual(self.status(rows, 1), "**missed**")  # 0.995× on the first
        self.assertIn("shape0 0.99×", rows[1][2])
        self.assertIn("1 of 2 shapes, 0.99–5.00×", rows[1][2])

    def test_conv_peak(self):
        # 100 GMAC in 2 ms = 50 GMAC/s = 50 % of a 100 GMAC/s peak: met; 2.01 ms: under.
        self.assertEqual(self.status(goals.goal_conv(conv_measure([2.0], [9], [9])), 2), "**met**")
        rows = goals.goal_conv(conv_measure([2.01], [9], [9]))
        self.assertEqual(self.status(rows, 2), "**missed**")
        self.assertIn("short: shape0 50 %", rows[2][2])

    def test_conv_verdict_over_the_models_shapes(self):
        m = conv_measure([1.0, 1.0, 1.0], [2.0, 1.5, 0.5], [2.0, 1.5, 0.5],
                         ids=["3x3_24to24_48x88", "1x1_48to6_100x100", "dw3x3_256_128x128"])
        rows = goals.goal_conv(m)
        self.assertEqual(self.status(rows, 0), "**met**")  # the depthwise's 0.5× is not a model shape
        self.assertIn("other bench shapes: dw3x3_256_128x128 0.50×", rows[0][2])
        m["ort"][("1x1_48to6_100x100", "s8s8", 1)]["median_ms"] = 0.9
        rows = goals.goal_conv(m)
        self.assertEqual(self.status(rows, 0), "**missed**")
        self.assertIn("short: 1x1_48to6_100x100 0.90×", rows[0][2])

    def test_dcn_needs_every_shape(self):
        m = f32_measure({"a": 1.0, "b": 1.0}, {"a": 4.0, "b": 3.9})
        self.assertEqual(self.status(goals.goal_f32(m, "DCN", 4)), "**missed**")
        m = f32_measure({"a": 1.0, "b": 1.0}, {"a": 4.0, "b": 4.1})
        self.assertEqual(self.status(goals.goal_f32(m, "DCN", 4)), "**met**")

    def test_attention_kept_table_row(self):
        m = f32_measure({"a": 1.0}, {"a": 1.5}, {("a", "kept_table"): 0.5})
        rows = goals.goal_f32(m, "attention", 2)
        self.assertEqual([r[1] for r in rows], ["**missed**", "**met**"])  # 1.5× fresh, 3× kept

    def test_voxel_against_naive_scatter(self):
        m = f32_measure({"n": 1.0}, {"n": 50.0}, {("n", "naive_scatter"): 9.9})
        self.assertEqual(self.status(goals.goal_voxel(m)), "**missed**")  # ORT's 50× does not count
        m["ours"][("n", "naive_scatter")] = 10.0
        self.assertEqual(self.status(goals.goal_voxel(m)), "**met**")

    def test_whole_model_median_of_runs(self):
        def run(x, seg, frame, rss_x=10, rss_o=100):
            return {"xalign int8 (whole frame)": (x, None, rss_x), "ORT f32 1T": (frame, seg, rss_o),
                    "ORT int8 1T": (frame, seg, rss_o)}
        rows = goals.goal_whole([run(10, 31, 60), run(10, 29, 60), run(10, 30, 60)])
        self.assertEqual([r[1] for r in rows], ["**met**", "**met**", "**met**"])  # 3.0×, 6×, 0.1×
        rows = goals.goal_whole([run(10, 29, 60), run(10, 29.9, 60, 31), run(10, 40, 20, 31)])
        self.assertEqual([r[1] for r in rows], ["**missed**", "**met**", "**missed**"])
        self.assertIn("2.99× median", rows[0][2])

    def test_arena_line(self):
        text = ("nodes:\n    0 conv2d\narena: 3642064 bytes (scratch 1402030 at 0); liveness lower bound "
                "3468000 bytes (1.050×), reached at step 40\n")
        self.assertEqual(goals.parse_arena(text), (3642064, 3468000))
        self.assertEqual(goals.goal_arena(105, 100, "m")[0][1], "**met**")  # exactly 1.05×
        self.assertEqual(goals.goal_arena(106, 100, "m")[0][1], "**missed**")
        self.assertEqual(goals.goal_arena(3642064, 3468000, "m")[0][1], "**missed**")  # 1.0502×
        with self.assertRaises(ValueError):
            goals.parse_arena("no arena here")

if __name__ == "__main__":
    unittest.main()
