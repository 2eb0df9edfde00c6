//! The lab drawn offscreen: the same app as the window (viewer, panel, sim loop), its
//! frames drawn back to back into a texture on the GPU, or on lavapipe, with no
//! window and no display. It is how the window's frame time is measured where no
//! display can be had, as on a headless GPU machine: each frame is the UI's work
//! (egui_kittest runs the app's `logic` and `ui`), then its drawing, waited for until the
//! device is done. Presenting to a screen is not in it. `--screenshot` is read back
//! from the same texture, so the picture is what was drawn.

use std::iter::once;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use egui_kittest::wgpu::WgpuTestRenderer;
use egui_kittest::Harness;
use re_viewer::external::eframe::egui_wgpu::{wgpu, RenderState, RendererOptions, ScreenDescriptor};
use re_viewer::external::egui;

use super::app::{finish, lab_app, save_rgba_png, start, AppParts, LabApp, Viewer, WindowOptions};
use super::controls::Controls;
use super::frames::{mean_p95, KEPT};
use super::panel::Panel;

/// How long a frame's drawing may take before the device is taken for lost.
const DRAW_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs the lab offscreen on `controls` for `opts.quit_after` seconds, then prints the
/// frame times as the window does, and the drawing's share.
pub fn run_offscreen(controls: Controls, mut opts: WindowOptions) -> Result<()> {
    if opts.viewer != Viewer::Embedded {
        bail!("the offscreen lab draws the embedded viewer: --viewer spawn/connect has nothing to draw");
    }
    // With a screenshot and no --quit-after it closes once the picture is taken, as
    // the window does.
    let quit_after = match (opts.quit_after, &opts.screenshot) {
        (Some(quit_after), Some((_, after))) if *after >= quit_after => {
            bail!("--screenshot-after {after} is not before --quit-after {quit_after}: the offscreen lab would end first")
        }
        (Some(quit_after), _) => quit_after,
        (None, Some((_, after))) => *after,
        (None, None) => bail!("the offscreen lab needs --quit-after S (or --screenshot F): it has no window to close"),
    };
    let [w, h] = opts.size.unwrap_or([1600.0, 1000.0]);
    let mut s = start(controls, &mut opts)?;
    let frames = std::sync::Arc::new(std::sync::Mutex::new(None));
    let parts = AppParts {
        panel: Panel::new(s.controls.clone(), s.status.clone()),
        rx: s.rx.take(),
        msaa: opts.msaa,
        memory_limit: opts.memory_limit,
        // Both kept here, on the drawing's clock: the screenshot is read from the drawn
        // texture (not by the app through the harness's renderer), and the run ends once
        // it is taken and the time is up.
        screenshot: None,
        quit_after: None,
        resize: None,
        frames: frames.clone(),
    };
    let spare_panel = Panel::new(s.controls.clone(), s.status.clone());
    let drawn = {
        let _guard = s.runtime.enter();
        draw_frames(&s.runtime, parts, spare_panel, egui::vec2(w, h), opts.screenshot.clone(), quit_after)
    };
    let ui = drawn.map(|d| {
        // Over the frames the frame times below are over.
        if let Some((mean, p95)) = mean_p95(&d[d.len().saturating_sub(KEPT)..]) {
            println!("{} frames; the last {}: drawing (until the device is done) {:.1} ms mean, {:.1} ms p95", d.len(), d.len().min(KEPT), mean * 1e3, p95 * 1e3);
        }
    });
    finish(s, ui, &frames, true)
}

/// The app's frames, each stepped and drawn, until it closes itself; the drawing's
/// durations (s). `screenshot`: a PNG of the first frame drawn that many seconds in;
/// the frames end at `quit_after` s, or when the app asks to close (Ctrl-C).
fn draw_frames(runtime: &tokio::runtime::Runtime, parts: AppParts, spare_panel: Panel, size: egui::Vec2, mut screenshot: Option<(PathBuf, f64)>, quit_after: f64) -> Result<Vec<f64>> {
    let rs = render_state(runtime)?;
    let info = rs.adapter.get_info();
    println!("drawing offscreen at {}x{} on {} ({:?}, {:?}; driver {} {})", size.x, size.y, info.name, info.backend, info.device_type, info.driver, info.driver_info);
    let mut made = None;
    let mut harness = Harness::builder()
        .with_size(size)
        // What egui predicts a frame's dt to be in a window at 60 Hz; the harness's own is 0.25 s.
        .with_step_dt(1.0 / 60.0)
        .renderer(WgpuTestRenderer::from_render_state(rs.clone()))
        .build_eframe(|cc| match lab_app(cc, parts) {
            Ok(app) => app,
            // The harness needs an app: a panel alone stands in until the error is said.
            Err(e) => {
                made = Some(e);
                LabApp::panel_only(spare_panel)
            }
        });
    if let Some(e) = made {
        return Err(e);
    }
    // Building the harness ran the app for a few frames it did not draw.
    harness.state_mut().restart_frame_stats();
    let began = Instant::now();
    let mut target = Target::new(&rs, &harness.ctx);
    let mut drawing = Vec::new();
    loop {
        // egui's clock is the wall's, as in a window (the harness leaves it unset).
        harness.input_mut().time = Some(began.elapsed().as_secs_f64());
        harness.step();
        if harness.output().viewport_output.values().flat_map(|v| v.commands.iter()).any(|c| matches!(c, egui::ViewportCommand::Close)) {
            return Ok(drawing);
        }
        if !target.fits(&harness.ctx) {
            target = Target::new(&rs, &harness.ctx);
        }
        let t = Instant::now();
        target.draw(&rs, &harness.ctx, harness.output())?;
        drawing.push(t.elapsed().as_secs_f64());
        if let Some((path, _)) = screenshot.take_if(|(_, after)| began.elapsed().as_secs_f64() >= *after) {
            let (w, h, rgba) = target.read(&rs)?;
            save_rgba_png(&path, w, h, &rgba)?;
            println!("wrote {}", path.display());
            // The read-back and the PNG are not a frame's time.
            harness.state_mut().skip_next_interval();
        }
        // Ctrl-C: the app asks to close (`LabApp::logic`), seen at the next step.
        if screenshot.is_none() && began.elapsed().as_secs_f64() >= quit_after {
            return Ok(drawing);
        }
    }
}

/// A device as the window would get one (re_viewer's adapter choice and device
/// limits), with no surface to present to.
fn render_state(runtime: &tokio::runtime::Runtime) -> Result<RenderState> {
    let config = re_viewer::native::eframe_options(None).wgpu_options;
    let instance = runtime.block_on(config.wgpu_setup.new_instance());
    runtime
        .block_on(RenderState::create(&config, &instance, None, RendererOptions::default()))
        .map_err(|e| anyhow!("no graphics device to draw the lab on (a Vulkan driver, or lavapipe: mesa-vulkan-drivers): {e}"))
}

/// The texture frames are drawn into, at the harness's size in pixels.
struct Target {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    size: [u32; 2],
}

impl Target {
    fn pixels(ctx: &egui::Context) -> [u32; 2] {
        let s = ctx.content_rect().size() * ctx.pixels_per_point();
        [s.x.round().max(1.0) as u32, s.y.round().max(1.0) as u32]
    }

    fn new(rs: &RenderState, ctx: &egui::Context) -> Self {
        let size = Self::pixels(ctx);
        let texture = rs.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("dldl lab offscreen frame"),
            size: wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: rs.target_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        Self { texture, view, size }
    }

    fn fits(&self, ctx: &egui::Context) -> bool {
        self.size == Self::pixels(ctx)
    }

    /// One frame's drawing as eframe's window does it (buffers, the paint callbacks'
    /// prepare and paint, one render pass), then a wait until the device is idle.
    fn draw(&self, rs: &RenderState, ctx: &egui::Context, output: &egui::FullOutput) -> Result<()> {
        let screen = ScreenDescriptor { size_in_pixels: self.size, pixels_per_point: ctx.pixels_per_point() };
        let shapes = ctx.tessellate(output.shapes.clone(), ctx.pixels_per_point());
        let mut renderer = rs.renderer.write();
        let mut encoder = rs.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("dldl lab offscreen") });
        let callbacks = renderer.update_buffers(&rs.device, &rs.queue, &mut encoder, &shapes, &screen);
        {
            let mut pass = encoder
                .begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("dldl lab offscreen"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &self.view,
                        resolve_target: None,
                        ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::BLACK), store: wgpu::StoreOp::Store },
                        depth_slice: None,
                    })],
                    ..Default::default()
                })
                .forget_lifetime();
            renderer.render(&mut pass, &shapes, &screen);
        }
        rs.queue.submit(callbacks.into_iter().chain(once(encoder.finish())));
        rs.device
            .poll(wgpu::PollType::Wait { submission_index: None, timeout: Some(DRAW_TIMEOUT) })
            .map_err(|e| anyhow!("the graphics device did not finish a frame: {e}"))?;
        Ok(())
    }

    /// The last frame drawn, as RGBA8: its width, height and pixels.
    fn read(&self, rs: &RenderState) -> Result<(usize, usize, Vec<u8>)> {
        let bgra = match self.texture.format() {
            wgpu::TextureFormat::Rgba8Unorm | wgpu::TextureFormat::Rgba8UnormSrgb => false,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb => true,
            f => bail!("cannot read back a frame drawn in {f:?}"),
        };
        let [w, h] = self.size.map(|v| v as usize);
        // Rows of a texture-to-buffer copy are padded to 256 bytes.
        let row = (w * 4).div_ceil(256) * 256;
        let buffer = rs.device.create_buffer(&wgpu::BufferDescriptor { label: Some("dldl lab screenshot"), size: (row * h) as u64, usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let mut encoder = rs.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("dldl lab screenshot") });
        encoder.copy_texture_to_buffer(
            self.texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo { buffer: &buffer, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row as u32), rows_per_image: None } },
            wgpu::Extent3d { width: self.size[0], height: self.size[1], depth_or_array_layers: 1 },
        );
        rs.queue.submit(once(encoder.finish()));
        let (tx, rx) = std::sync::mpsc::channel();
        buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| drop(tx.send(r)));
        rs.device
            .poll(wgpu::PollType::Wait { submission_index: None, timeout: Some(DRAW_TIMEOUT) })
            .map_err(|e| anyhow!("the graphics device did not finish the screenshot's copy: {e}"))?;
        rx.recv()
            .map_err(|_| anyhow!("the screenshot's read-back never came"))?
            .map_err(|e| anyhow!("cannot read the screenshot back: {e}"))?;
        let mapped = buffer.slice(..).get_mapped_range().map_err(|e| anyhow!("cannot read the screenshot back: {e}"))?;
        let mut rgba = Vec::with_capacity(w * h * 4);
        for line in mapped.chunks_exact(row) {
            for px in line[..w * 4].chunks_exact(4) {
                rgba.extend_from_slice(&if bgra { [px[2], px[1], px[0], px[3]] } else { [px[0], px[1], px[2], px[3]] });
            }
        }
        Ok((w, h, rgba))
    }
}
