#include "bilinear_bag_sum.hpp"

#include <openvino/core/parallel.hpp>

#include <cmath>
#include <cstdint>

namespace sparc {
namespace {

constexpr size_t TABLE = 0, UV = 1, VIEW = 2, WEIGHTS = 3;  // input ports, in the ONNX node's order
constexpr size_t CORNERS = 4;

// The level's geometry, from the node's attributes.
struct Level {
    size_t offset, height, width, cams;
};

// The four bilinear corners of one sample: their table rows (relative to the level's first row) and
// weights, grid_sample(align_corners=False, zeros); a corner off the map gets weight 0 (and row 0).
struct Corners {
    size_t row[CORNERS];
    float weight[CORNERS];
};

inline Corners corners(float u, float v, size_t view, const Level& lv) {
    const float w = static_cast<float>(lv.width), h = static_cast<float>(lv.height);
    // clamped far outside the map, still off it: no overflow when cast below
    const float x = std::fmin(std::fmax(u * w - 0.5f, -2.0f), w + 1.0f);
    const float y = std::fmin(std::fmax(v * h - 0.5f, -2.0f), h + 1.0f);
    const float x0 = std::floor(x), y0 = std::floor(y);
    const float fx = x - x0, fy = y - y0;
    const float xs[CORNERS] = {x0, x0 + 1.0f, x0, x0 + 1.0f};
    const float ys[CORNERS] = {y0, y0, y0 + 1.0f, y0 + 1.0f};
    const float ws[CORNERS] = {(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy};
    Corners out{};
    for (size_t k = 0; k < CORNERS; ++k) {
        // false for a NaN coordinate too: such a sample reads nothing
        const bool inside = xs[k] >= 0.0f && xs[k] <= w - 1.0f && ys[k] >= 0.0f && ys[k] <= h - 1.0f;
        out.weight[k] = inside ? ws[k] : 0.0f;
        out.row[k] = inside ? view * lv.height * lv.width + static_cast<size_t>(xs[k]) * lv.height +
                                  static_cast<size_t>(ys[k])
                            : 0;
    }
    return out;
}

// acc[d] += coef * row[d] for one group's D channels; D fixed at compile time unrolls it into registers.
template <size_t D>
inline void axpy_fixed(float coef, const float* row, float* acc) {
    for (size_t d = 0; d < D; ++d)
        acc[d] += coef * row[d];
}

inline void axpy(float coef, const float* row, float* acc, size_t D) {
    switch (D) {
    case 16: axpy_fixed<16>(coef, row, acc); break;
    case 32: axpy_fixed<32>(coef, row, acc); break;
    case 64: axpy_fixed<64>(coef, row, acc); break;
    default:
        for (size_t d = 0; d < D; ++d)
            acc[d] += coef * row[d];
    }
}

template <typename I>
void check_views(const I* view, size_t B, size_t S, size_t cams) {
    for (size_t i = 0; i < B * S; ++i) {
        if (view[i] < 0 || static_cast<size_t>(view[i]) >= cams) {
            OPENVINO_THROW("sparc::BilinearBagSum: view[", i / S, ", ", i % S, "] = ", static_cast<int64_t>(view[i]),
                           " is outside the level's ", cams, " views (re-export, or check the view selection)");
        }
    }
}

// One bag: out [C] = sum over its samples and their corners of (group weight x corner weight) x row,
// in the reference's order (sample by sample, corner by corner), so the sums match its bag sum.
template <typename I>
void one_bag(const float* rows, const float* uv, const I* view, const float* w, float* out, size_t C, size_t G,
             size_t S, const Level& lv) {
    const size_t D = C / G;
    for (size_t c = 0; c < C; ++c)
        out[c] = 0.0f;
    for (size_t s = 0; s < S; ++s) {
        const Corners cs = corners(uv[2 * s], uv[2 * s + 1], static_cast<size_t>(view[s]), lv);
        for (size_t k = 0; k < CORNERS; ++k) {
            if (cs.weight[k] == 0.0f)
                continue;  // off the map, or an exact zero bilinear weight: its row is never read
            const float* row = rows + cs.row[k] * C;
            for (size_t g = 0; g < G; ++g) {
                const float coef = w[g * S + s] * cs.weight[k];
                if (coef != 0.0f)
                    axpy(coef, row + g * D, out + g * D, D);
            }
        }
    }
}

// Bags split over OpenVINO's threads (the compiled model's INFERENCE_NUM_THREADS arena).
template <typename I>
void bilinear_bag_sum(const float* table, const float* uv, const I* view, const float* w, float* out, size_t C,
                      size_t B, size_t G, size_t S, const Level& lv) {
    check_views(view, B, S, lv.cams);
    const float* rows = table + lv.offset * C;  // the level's first row
    ov::parallel_for(B, [&](size_t b) {
        one_bag(rows, uv + b * S * 2, view + b * S, w + b * G * S, out + b * C, C, G, S, lv);
    });
}

}  // namespace

BilinearBagSum::BilinearBagSum(const ov::Output<ov::Node>& table,
                               const ov::Output<ov::Node>& uv,
                               const ov::Output<ov::Node>& view,
                               const ov::Output<ov::Node>& weights,
                               int64_t offset,
                               int64_t height,
                               int64_t width,
                               int64_t cams)
    : Op({table, uv, view, weights}),
      m_offset(offset),
      m_height(height),
      m_width(width),
      m_cams(cams) {
    constructor_validate_and_infer_types();
}

void BilinearBagSum::validate_and_infer_types() {
    NODE_VALIDATION_CHECK(this, get_input_size() == 4, "takes table, uv, view, weights; got ", get_input_size(),
                          " inputs");
    NODE_VALIDATION_CHECK(this, m_offset >= 0 && m_height > 0 && m_width > 0 && m_cams > 0,
                          "wants offset >= 0 and positive height, width, cams; got offset ", m_offset, ", height ",
                          m_height, ", width ", m_width, ", cams ", m_cams);
    const auto& table = get_input_partial_shape(TABLE);
    const auto& uv = get_input_partial_shape(UV);
    const auto& view = get_input_partial_shape(VIEW);
    const auto& weights = get_input_partial_shape(WEIGHTS);
    NODE_VALIDATION_CHECK(this,
                          table.rank().compatible(2) && uv.rank().compatible(3) && view.rank().compatible(2) &&
                              weights.rank().compatible(3),
                          "wants table [R, C], uv [B, S, 2], view [B, S], weights [B, G, S]; got ", table, ", ", uv,
                          ", ", view, ", ", weights);
    const auto& vtype = get_input_element_type(VIEW);
    NODE_VALIDATION_CHECK(this, vtype.is_dynamic() || vtype == ov::element::i64 || vtype == ov::element::i32,
                          "view must be int64 or int32, got ", vtype);
    ov::PartialShape out{ov::Dimension::dynamic(), ov::Dimension::dynamic()};
    if (weights.rank().is_static())
        out[0] = weights[0];
    if (table.rank().is_static())
        out[1] = table[1];
    set_output_type(0, get_input_element_type(TABLE), out);
}

std::shared_ptr<ov::Node> BilinearBagSum::clone_with_new_inputs(const ov::OutputVector& new_args) const {
    check_new_args_count(this, new_args);
    return std::make_shared<BilinearBagSum>(new_args.at(TABLE), new_args.at(UV), new_args.at(VIEW),
                                            new_args.at(WEIGHTS), m_offset, m_height, m_width, m_cams);
}

bool BilinearBagSum::visit_attributes(ov::AttributeVisitor& visitor) {
    visitor.on_attribute("offset", m_offset);
    visitor.on_attribute("height", m_height);
    visitor.on_attribute("width", m_width);
    visitor.on_attribute("cams", m_cams);
    return true;
}

bool BilinearBagSum::has_evaluate() const {
    const auto vtype = get_input_element_type(VIEW);
    return get_input_element_type(TABLE) == ov::element::f32 && get_input_element_type(UV) == ov::element::f32 &&
           get_input_element_type(WEIGHTS) == ov::element::f32 &&
           (vtype == ov::element::i64 || vtype == ov::element::i32);
}

bool BilinearBagSum::evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const {
    const auto ts = inputs[TABLE].get_shape(), us = inputs[UV].get_shape();
    const auto vs = inputs[VIEW].get_shape(), ws = inputs[WEIGHTS].get_shape();
    const size_t R = ts[0], C = ts[1], B = ws[0], G = ws[1], S = ws[2];
    const Level lv{static_cast<size_t>(m_offset), static_cast<size_t>(m_height), static_cast<size_t>(m_width),
                   static_cast<size_t>(m_cams)};
    OPENVINO_ASSERT(us[0] == B && us[1] == S && us[2] == 2 && vs[0] == B && vs[1] == S && G > 0 && C % G == 0,
                    "sparc::BilinearBagSum: table ", ts, ", uv ", us, ", view ", vs, ", weights ", ws,
                    " do not fit [R, C], [B, S, 2], [B, S], [B, G, S] with C % G == 0");
    OPENVINO_ASSERT(lv.offset + lv.cams * lv.height * lv.width <= R, "sparc::BilinearBagSum: the level's rows [",
                    lv.offset, ", ", lv.offset + lv.cams * lv.height * lv.width, ") lie outside the table's ", R,
                    " rows (re-export: the graph's attributes do not fit its feature table)");
    outputs[0].set_shape({B, C});
    float* out = outputs[0].data<float>();
    const float* table = inputs[TABLE].data<const float>();
    const float* uv = inputs[UV].data<const float>();
    const float* w = inputs[WEIGHTS].data<const float>();
    if (inputs[VIEW].get_element_type() == ov::element::i64)
        bilinear_bag_sum(table, uv, inputs[VIEW].data<const int64_t>(), w, out, C, B, G, S, lv);
    else
        bilinear_bag_sum(table, uv, inputs[VIEW].data<const int32_t>(), w, out, C, B, G, S, lv);
    return true;
}

}  // namespace sparc
